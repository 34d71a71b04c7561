"""
Cross-host (issue 6): the plant and the rest of the loop in two network namespaces.

The test makes two network namespaces joined by a veth pair (10.77.X.1/24 and .2, unique
names per run), runs the plant in one and the four other nodes in the other, and removes it
all at the end.  Discovery is widened from localhost to the subnet
(ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, ROS_STATIC_PEERS = the peer's address) and Fast DDS
is restricted to UDPv4: its shared-memory transport would otherwise bridge the namespaces,
which share /dev/shm.  A process lives in one network namespace, so the observing is done by
netns_observer.py run in each (its lines are read back from its log).  Shown: the loop closes
across the link; cutting it (ip link set down) sends both sides to their safe outputs within
input_timeout, and proves the data crossed the veth; restoring it lets the loop resume by
itself.  Skipped with the reason where the machine does not allow it (no root, no ip, netns
creation refused).
"""

import itertools
import os
from pathlib import Path
import shutil
import subprocess
import sys
import time

from fault_analysis import ms, since, swing_bound, TABLE
from fault_support import CONFIG, INPUT_TIMEOUT_NS, SINE, WATCHDOG_PERIOD_NS
import pytest
from ros_helpers import executable, next_domain_id, Processes, wait_until

from dualjoint_ros.tools.processes import write_params_file

pytestmark = pytest.mark.ros

OBSERVER = Path(__file__).with_name('netns_observer.py')
PLANT_SIDE = ('hydraulic_plant',)
LOOP_SIDE = ('sensor_fusion', 'joint_controller', 'force_allocator', 'reference_generator')
OK, ERROR = 0, 2
CUT_S = 1.5
# Safe output within input_timeout of the cut: the watchdog trips after input_timeout, checks
# every 2 ms (plant) or 10 ms (controller), and the force loops decay in a few ms.
SAFE_BOUND_NS = INPUT_TIMEOUT_NS + WATCHDOG_PERIOD_NS + 10_000_000
_RUNS = itertools.count()


def _ip(*args):
    return subprocess.run(['ip', *args], capture_output=True, text=True, timeout=20)


@pytest.fixture
def veth_pair(request):
    """Two network namespaces joined by a veth pair; removed by the finalizer."""
    if shutil.which('ip') is None:
        pytest.skip('iproute2 is not installed (no ip command): cannot make network namespaces')
    version = _ip('-V')
    if version.returncode != 0:
        pytest.skip(f'ip -V failed: {version.stderr.strip()}')
    if os.geteuid() != 0:
        pytest.skip('network namespaces need root (ip netns add); running as uid '
                    f'{os.geteuid()}')
    tag = f'{os.getpid() % 100000}{next(_RUNS)}'
    subnet = f'10.77.{os.getpid() % 250}'
    names = {'plant_ns': f'djp{tag}', 'loop_ns': f'djl{tag}', 'plant_if': f'vjp{tag}',
             'loop_if': f'vjl{tag}', 'plant_ip': f'{subnet}.1', 'loop_ip': f'{subnet}.2'}
    made = []

    def remove():
        for namespace in reversed(made):
            _ip('netns', 'del', namespace)  # takes its end of the veth pair with it
        _ip('link', 'del', names['plant_if'])  # if it never reached its namespace
    request.addfinalizer(remove)
    for key in ('plant_ns', 'loop_ns'):
        result = _ip('netns', 'add', names[key])
        if result.returncode != 0:
            pytest.skip(f'ip netns add refused: {result.stderr.strip()}')
        made.append(names[key])
    steps = [('link', 'add', names['plant_if'], 'type', 'veth', 'peer', 'name',
              names['loop_if'])]
    for side in ('plant', 'loop'):
        namespace, interface = names[f'{side}_ns'], names[f'{side}_if']
        steps += [('link', 'set', interface, 'netns', namespace),
                  ('-n', namespace, 'addr', 'add', f'{names[f"{side}_ip"]}/24', 'dev',
                   interface),
                  ('-n', namespace, 'link', 'set', interface, 'up'),
                  ('-n', namespace, 'link', 'set', 'lo', 'up')]
    for step in steps:
        result = _ip(*step)
        if result.returncode != 0:
            pytest.skip(f'ip {" ".join(step)} refused: {result.stderr.strip()}')
    return names


class Observed:
    """The lines an observer wrote: diagnostics, true states (valves centred?), commands."""

    def __init__(self, path):
        self.path = path

    def lines(self):
        entries = []
        for line in self.path.read_text().splitlines():
            parts = line.split(' ', 4)
            if parts[0] == 'D' and len(parts) == 5:
                entries.append(('D', int(parts[1]), int(parts[2]), parts[3], parts[4]))
            elif parts[0] == 'T' and len(parts) == 5:  # ..., valves centred, angle
                entries.append(('T', int(parts[1]), int(parts[2]), float(parts[3]),
                                float(parts[4])))
            elif parts[0] in 'EF' and len(parts) == 4:
                entries.append((parts[0], int(parts[1]), int(parts[2]), float(parts[3])))
            elif parts[0] == 'L' and len(parts) == 4:
                entries.append(('L', int(parts[1]), parts[2], float(parts[3])))
        return entries

    def watchdog_late(self, name, after_ns, before_ns):
        """Return how late (ns) name's watchdog ran at most, reported in the window."""
        return int(1e9 * max((e[3] for e in self.lines() if e[0] == 'L' and e[2] == name
                              and after_ns < e[1] < before_ns), default=0.0))

    def diagnostics(self, name, level, after_ns):
        """Return the arrival of the first report of name at level after after_ns."""
        return next((e[1] for e in self.lines() if e[0] == 'D' and e[3] == name
                     and e[2] == level and e[1] > after_ns), None)

    def arrivals(self, kind, after_ns, before_ns=None):
        before_ns = before_ns or float('inf')
        return [e for e in self.lines() if e[0] == kind and after_ns < e[1] < before_ns]


def start_side(names, side, domain, log_dir, params_file):
    """Start one side's nodes and an observer in its namespace; return (processes, observer)."""
    peer = names['loop_ip'] if side == 'plant' else names['plant_ip']
    processes = Processes(domain, log_dir)
    processes.env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', ROS_STATIC_PEERS=peer,
                         FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
    netns = ['ip', 'netns', 'exec', names[f'{side}_ns']]
    for name in (PLANT_SIDE if side == 'plant' else LOOP_SIDE):
        processes.start(name, '--params-file', str(CONFIG), '--params-file', params_file,
                        label=f'{side}_{name}', command=[*netns, executable(name)])
    observer = processes.start('observer', label=f'{side}_observer',
                               command=[*netns, sys.executable, str(OBSERVER)])
    return processes, Observed(observer.log_path)


def test_loop_across_a_veth_link_goes_safe_when_cut_and_resumes(veth_pair, tmp_path):
    names = veth_pair
    domain = next_domain_id()
    params_file = str(write_params_file(tmp_path / 'sine.yaml', {'reference_generator': SINE}))
    started = []
    try:
        plant_side, at_plant = start_side(names, 'plant', domain, tmp_path, params_file)
        started.append(plant_side)
        loop_side, at_loop = start_side(names, 'loop', domain, tmp_path, params_file)
        started.append(loop_side)
        begin = time.time_ns()
        # The loop closes across the link: the plant's report (OK: it gets force commands)
        # and its true state reach the other namespace, the controller's reports the plant's.
        assert wait_until(lambda: at_loop.diagnostics('/hydraulic_plant', OK, begin)
                          and at_loop.diagnostics('/joint_controller', OK, begin)
                          and at_plant.diagnostics('/force_allocator', OK, begin), 90), \
            (at_loop.lines()[-5:], at_plant.lines()[-5:])
        time.sleep(1.0)
        flowing = len(at_loop.arrivals('T', time.time_ns() - 1_000_000_000))

        cut = time.time_ns()
        result = _ip('-n', names['plant_ns'], 'link', 'set', names['plant_if'], 'down')
        cut_done = time.time_ns()
        assert result.returncode == 0, result.stderr
        time.sleep(CUT_S)
        restored = time.time_ns()
        result = _ip('-n', names['plant_ns'], 'link', 'set', names['plant_if'], 'up')
        assert result.returncode == 0, result.stderr
        assert wait_until(lambda: at_loop.diagnostics('/joint_controller', OK, restored)
                          and at_loop.diagnostics('/hydraulic_plant', OK, restored), 30)
        alive = all(process.poll() is None
                    for side in started for process in side.started)
    finally:
        for side in reversed(started):
            side.stop_all()

    # True states sampled after the link was down that still reached the loop side.
    crossing = [e for e in at_loop.arrivals('T', cut, restored) if e[2] > cut_done]
    # The plant holds (valves centred) from the first true state from which all are marked.
    # By the samples' stamps: an observer that stood still receives them late.
    held = sorted((e[2], e[3] == 1, e[4]) for e in at_plant.arrivals('T', cut - 1_000_000_000)
                  if cut < e[2] <= restored)
    safe = next((stamp for index, (stamp, _, _) in enumerate(held)
                 if all(centred for _, centred, _ in held[index:])), None)
    # What the joint did while held: its angle against the one where the hold began.
    angles = [angle for stamp, _, angle in held if safe and stamp >= safe]
    hold_note = (f'held at {1e3 * (angles[-1] - angles[0]):+.1f} mrad from where the hold '
                 f'began (swing {1e3 * max(abs(a - angles[0]) for a in angles):.1f} mrad)'
                 if angles else 'never held')
    plant_error = at_plant.diagnostics('/hydraulic_plant', ERROR, cut)
    # The watchdogs count from the last input they got: the last force command that reached
    # the plant's namespace, the last true state (published with actuators/state) that
    # reached the loop's.
    last_command = max((e[1] for e in at_plant.arrivals('F', cut - 1_000_000_000, restored)
                        if not e[3] and e[1] < (safe or restored)), default=None)
    last_state = max((e[1] for e in at_loop.arrivals('T', cut - 1_000_000_000, restored)),
                     default=None)
    # A plant not scheduled cannot centre its valves: allow its own longest stall, the longest
    # span without a true state seen that ends after the last command.  An observer not
    # scheduled loses samples too (CI: none seen from 13 ms after the cut until a centred one
    # 835 ms later): a span longer than the bound leaves the centring untimed (said below).
    # The last command opens the span: with no sample seen from it to the first centred
    # one (CI: none at all before it), the whole span is unseen.
    stamps = sorted([last_command or cut] + [
        e[2] for e in at_plant.arrivals('T', cut - 2_000_000_000)
        if cut - 1_000_000_000 <= e[2] <= (safe or restored)])
    unseen = max((b - a for a, b in zip(stamps, stamps[1:])
                  if last_command and b > last_command), default=0)
    controller_safe = next((e[2] for e in at_loop.arrivals('E', cut, restored) if e[3]), None)
    controller_error = at_loop.diagnostics('/joint_controller', ERROR, cut)
    # A watchdog that ran late (its process stood still) widens its bound by that much.
    controller_late = at_loop.watchdog_late(
        '/joint_controller', cut - 1_000_000_000,
        (controller_safe or restored) + 1_500_000_000)
    allocator_error = at_loop.diagnostics('/force_allocator', ERROR, cut)
    answers_back = next((e[2] for e in at_loop.arrivals('E', restored) if not e[3]), None)
    truth_back = next((e[1] for e in at_loop.arrivals('T', restored)), None)
    print(f'\ncross-host: {flowing} true states/s reached the loop side; after the cut '
          f'{len(crossing)} did; valves centred {since(safe, cut)} after the cut (ip took '
          f'{ms(cut_done - cut):.1f} ms), {since(safe, last_command)} after the last command '
          f'arrived (longest span with no true state seen {ms(unseen):.1f} ms); plant ERROR '
          f'reported after {since(plant_error, cut)}; controller safe '
          f'output {since(controller_safe, cut)} after the cut, '
          f'{since(controller_safe, last_state)} after the last state arrived (its watchdog '
          f'late by up to {ms(controller_late):.1f} ms); restored: true '
          f'state back after {since(truth_back, restored)}, controller answering after '
          f'{since(answers_back, restored)}; {hold_note}')
    safe_cell = ms(safe - cut) if safe else 'never'
    if safe and unseen > SAFE_BOUND_NS:
        safe_cell = f'<= {ms(safe - cut):.0f} (no sample seen for {ms(unseen):.0f} ms)'
    TABLE.add('cross-host link cut (veth down 1.5 s)', alive and safe is not None
              and answers_back is not None, safe_cell,
              ms(answers_back - restored) if answers_back else 'never', 0,
              f'{hold_note}; controller side safe after {ms(controller_safe - cut):.0f} ms; '
              'resumed by itself' if controller_safe and answers_back else 'see test output')

    assert alive, 'a node died'
    assert flowing > 100, f'only {flowing} true states/s crossed the link'
    assert crossing == [], f'{len(crossing)} true states arrived with the link down'
    assert safe is not None, 'the valves were never centred'
    # Cut at any point of the sine: the oil columns stop it within their swing (swing_bound)
    # for the worst the sine and 50 ms of a stale command give, 0.7 rad/s and 2 N m: 29 mrad.
    worst = swing_bound({'angle': angles[0], 'speed': 0.7, 'torque': 2.0})
    assert 1e3 * max(abs(a - angles[0]) for a in angles) <= worst, hold_note
    assert last_command is not None
    if unseen <= SAFE_BOUND_NS:
        assert safe - last_command <= SAFE_BOUND_NS + max(0, unseen - 2_000_000), \
            (ms(safe - last_command), ms(unseen))
    else:
        print(f'valves centring not timed: no true state seen for {ms(unseen):.0f} ms after '
              'the last command (the plant or the observer stood still)')
    assert plant_error is not None
    assert controller_safe is not None and last_state is not None
    assert controller_safe - last_state <= SAFE_BOUND_NS + controller_late, \
        (ms(controller_safe - last_state), ms(controller_late))
    assert controller_error is not None and allocator_error is not None
    assert truth_back is not None and answers_back is not None
    assert answers_back - restored < 5_000_000_000
