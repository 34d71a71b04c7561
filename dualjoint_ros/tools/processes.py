"""
Child processes of a tool run (experiment, loop benchmark, soak): started, watched, stopped.

Each process runs in its own session with its output in ``<log_dir>/<label>.log``, so stopping
it signals its whole process group: SIGINT, then SIGKILL after a timeout.
"""

import os
import signal
import subprocess
import time

import yaml

STOP_TIMEOUT = 10.0  # s (wall) after SIGINT before SIGKILL


def wait_until(predicate, timeout, step=0.05):
    """Poll predicate until it is true or timeout s pass; return its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return predicate()


def write_params_file(path, params, comment=''):
    """Write a --params-file YAML of {node: {name: value}} to path (a comment line first)."""
    document = {node: {'ros__parameters': values} for node, values in params.items()}
    path.write_text((f'# {comment}\n' if comment else '')
                    + yaml.safe_dump(document, sort_keys=False))
    return path


def raise_interrupt(signum, frame):
    """Signal handler: turn SIGTERM into KeyboardInterrupt, so a tool run cleans up as on ^C."""
    raise KeyboardInterrupt


def _signal_group(process, sig):
    """Send sig to the process's group; a group already gone is not an error."""
    try:
        os.killpg(process.pid, sig)
    except ProcessLookupError:
        pass


class ProcessGroup:
    """Processes started for one run, by label; check_alive() while it runs, stop_all() after."""

    def __init__(self, env, log_dir, error=RuntimeError):
        """Keep the environment, the log folder and the exception check_alive() raises."""
        self.env = env
        self.log_dir = log_dir
        self.error = error
        self.started = {}

    def start(self, label, argv):
        """Start argv with output to <log_dir>/<label>.log; return the Popen."""
        with open(self.log_dir / f'{label}.log', 'w') as log:
            process = subprocess.Popen(
                argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, start_new_session=True)
        process.label = label
        self.started[label] = process
        return process

    def tail(self, label, lines=15):
        """Return the last lines of a process's log."""
        text = (self.log_dir / f'{label}.log').read_text(errors='replace')
        return '\n'.join(text.splitlines()[-lines:])

    def check_alive(self):
        """Raise self.error naming the first started process that has exited, with its log."""
        for label, process in self.started.items():
            if process.poll() is not None:
                raise self.error(
                    f'{label} exited with code {process.returncode} before the run ended; '
                    f'its log: {self.log_dir / (label + ".log")}\n{self.tail(label)}')

    def stop(self, label, timeout=STOP_TIMEOUT):
        """SIGINT the process's group, SIGKILL it after timeout; return its exit code."""
        process = self.started.get(label)
        if process is None:
            return None
        if process.poll() is None:
            _signal_group(process, signal.SIGINT)
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                process.wait(5.0)
        return process.returncode

    def stop_all(self):
        """SIGINT every process still running, wait, SIGKILL stragglers; return exit codes."""
        for process in self.started.values():
            if process.poll() is None:
                _signal_group(process, signal.SIGINT)
        deadline = time.monotonic() + STOP_TIMEOUT
        codes = {}
        for label, process in self.started.items():
            try:
                codes[label] = process.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                codes[label] = process.wait(5.0)
        self.started = {}
        return codes
