"""
What the live view costs the loop: the plant's own timing without it, with it idle, with a client.

Usage (after ``source scripts/bootstrap.sh``):
``python scripts/live_view_cost.py --cycles 3 --phase 12 --domain-id 16``.

Starts the five nodes as separate processes (config/dualjoint.yaml), then runs ``--cycles``
rounds of three phases of ``--phase`` s each: no live_view process; live_view running with no
client; live_view with a Foxglove client (the tests' own, test/foxglove_ws.py) subscribed to
every channel and the scene.  The figures are the plant's per-second diagnostics
(deadline_hit_rate, latency_p50/p99_ms), the first 3 s of each phase skipped, and the CPU time
of the live_view process.  Alternating the phases spreads a shared machine's load over all
three.  Prints a Markdown table and the ratios against the phase without live_view.
"""

import argparse
import os
from pathlib import Path
import re
import sys
import tempfile
import threading
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
         'reference_generator')
SKIP = 3.0  # s skipped at the start of each phase


def main():
    """Run the phases and print the table."""
    from diagnostic_msgs.msg import DiagnosticArray
    from foxglove_ws import FoxgloveClient, wait
    import psutil
    import rclpy

    from dualjoint_ros.tools.processes import ProcessGroup

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cycles', type=int, default=3)
    parser.add_argument('--phase', type=float, default=12.0, help='s per phase')
    parser.add_argument('--domain-id', type=int, default=16)
    args = parser.parse_args()
    config = str(ROOT / 'config' / 'dualjoint.yaml')
    lib = Path(os.environ.get('DUALJOINT_LIB', ROOT / 'install' / 'dualjoint_ros' / 'lib'
                              / 'dualjoint_ros'))
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    log_dir = Path(tempfile.mkdtemp(prefix='live_view_cost_'))
    group = ProcessGroup(env, log_dir)
    rclpy.init(domain_id=args.domain_id)
    node = rclpy.create_node('live_view_cost')
    samples = []  # (monotonic s, hit rate, p50, p99)

    def keep(msg):
        for status in msg.status:
            if status.name == '/hydraulic_plant':
                values = {kv.key: kv.value for kv in status.values}
                try:
                    samples.append((time.monotonic(), float(values['deadline_hit_rate']),
                                    float(values['latency_p50_ms']),
                                    float(values['latency_p99_ms'])))
                except (KeyError, ValueError):
                    pass
    node.create_subscription(DiagnosticArray, '/diagnostics', keep, 50)
    running = True

    def spin():
        while running:
            rclpy.spin_once(node, timeout_sec=0.1)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    results = {'none': [], 'idle': [], 'client': []}
    cpu = {'idle': [], 'client': []}
    try:
        for name in NODES:
            group.start(name, [str(lib / name), '--ros-args', '--params-file', config])
        assert wait(lambda: len(samples) > 3, 60), 'no plant diagnostics'
        for cycle in range(args.cycles):
            for phase in ('none', 'idle', 'client'):
                client = view = None
                if phase != 'none':
                    view = group.start(f'live_view_{cycle}_{phase}', [
                        str(lib / 'live_view'), '--ros-args', '--params-file', config,
                        '-p', 'port:=0'])
                    log = log_dir / f'live_view_{cycle}_{phase}.log'
                    port = wait(lambda: re.search(r'ws://127\.0\.0\.1:(\d+)', log.read_text()),
                                30)
                    assert port, log.read_text()
                    if phase == 'client':
                        client = FoxgloveClient(int(port.group(1)))
                        wait(lambda: len(client.channels) >= 8, 10)
                        for channel in list(client.channels.values()):
                            client.subscribe(channel['topic'])
                start = time.monotonic()
                time.sleep(SKIP)
                proc = psutil.Process(view.pid) if view else None
                before = sum(proc.cpu_times()[:2]) if proc else 0.0
                time.sleep(args.phase - SKIP)
                if proc:
                    cpu[phase].append((sum(proc.cpu_times()[:2]) - before) / (args.phase - SKIP))
                results[phase] += [s for s in samples if s[0] > start + SKIP]
                if client is not None:
                    received = sum(len(m) for m in client.messages.values())
                    print(f'cycle {cycle}: client received {received} messages', flush=True)
                    client.close()
                if view is not None:
                    group.stop(view.label)
                print(f'cycle {cycle} {phase}: done', flush=True)
    finally:
        running = False
        spinner.join(2)
        group.stop_all()
        node.destroy_node()
        rclpy.try_shutdown()

    def mean(rows, index):
        return sum(r[index] for r in rows) / len(rows) if rows else float('nan')
    base = {i: mean(results['none'], i) for i in (1, 2, 3)}
    print('\n| phase | seconds | deadline hit rate | latency p50 ms | latency p99 ms | '
          'live_view CPU (cores) | hit-rate ratio | p99 ratio |')
    print('|---|---|---|---|---|---|---|---|')
    for phase, rows in results.items():
        cores = sum(cpu[phase]) / len(cpu[phase]) if cpu.get(phase) else 0.0
        print(f'| {phase} | {len(rows)} | {mean(rows, 1):.3f} | {mean(rows, 2):.3f} | '
              f'{mean(rows, 3):.3f} | {cores:.3f} | {mean(rows, 1) / base[1]:.3f} | '
              f'{mean(rows, 3) / base[3]:.3f} |')
    print(f'\nlogs: {log_dir}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
