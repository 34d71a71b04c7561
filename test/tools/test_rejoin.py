"""Tests of the quick-rejoin discovery profile and of the rejoin measurement."""

import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

import pytest
from ros_helpers import next_domain_id

from dualjoint_ros.tools import rejoin

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / 'config' / 'fastdds_fast_discovery.xml'
NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'
# A restart on a loaded shared machine has taken up to 10 s (Python start-up alone up to 7 s):
# this bound only catches a node that never rejoins.
REJOIN_BOUND_S = 60.0


def _duration_s(element):
    return float(element.findtext(f'{NS}sec', '0')) + \
        float(element.findtext(f'{NS}nanosec', '0')) * 1e-9


def test_profile_parses_and_only_tunes_discovery():
    root = ElementTree.parse(PROFILE).getroot()
    participants = root.findall(f'{NS}profiles/{NS}participant')
    assert len(participants) == 1
    participant = participants[0]
    assert participant.get('is_default_profile') == 'true'
    discovery = participant.find(f'{NS}rtps/{NS}builtin/{NS}discovery_config')
    assert [child.tag.replace(NS, '') for child in discovery] == [
        'initialAnnouncements', 'leaseAnnouncement']
    announcements = discovery.find(f'{NS}initialAnnouncements')
    assert int(announcements.findtext(f'{NS}count')) == 20
    assert _duration_s(announcements.find(f'{NS}period')) == pytest.approx(0.05)
    # The period must stay well below Fast DDS's default 20 s lease (left as it is).
    assert _duration_s(discovery.find(f'{NS}leaseAnnouncement')) == pytest.approx(0.1)


def test_scripts_load_the_profile_unless_the_user_set_one():
    for script in ('start_system.sh', 'demo'):
        text = (ROOT / 'scripts' / script).read_text()
        assert 'FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-' in text
        assert 'fastdds_fast_discovery.xml' in text


@pytest.mark.ros
def test_fast_dds_loads_the_profile_without_complaint(tmp_path):
    env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    code = ('import rclpy; rclpy.init(); node = rclpy.create_node("profile_check"); '
            'node.destroy_node(); rclpy.shutdown(); print("ok")')
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == 'ok'
    assert 'XMLPARSER' not in result.stderr and 'Error' not in result.stderr, result.stderr


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_a_killed_and_restarted_controller_rejoins(tmp_path):
    times = rejoin.measure_rejoin('joint_controller', 1, next_domain_id(), tmp_path,
                                  profile=PROFILE, settle_s=0.5, timeout=REJOIN_BOUND_S)
    print(f'\nrestarted joint_controller: loop closed {times[0]["closed_s"]:.2f} s after the '
          f'restart (node running after {times[0]["running_s"]} s)')
    assert len(times) == 1
    assert 0.0 < times[0]['closed_s'] < REJOIN_BOUND_S
    # The loop cannot close before the restarted node runs (a held plant is not a closed
    # loop: the measurement waits for a sample that obeys commands again).
    if times[0]['running_s'] is not None:
        assert times[0]['closed_s'] >= times[0]['running_s']


def test_running_time_is_read_from_the_node_log(tmp_path):
    log = tmp_path / 'node.log'
    log.write_text('[INFO] [1797485587.014949160] [joint_controller]: /joint_controller running\n')
    assert rejoin.running_at_ns(log) == 1797485587014949160
    assert rejoin.running_at_ns(tmp_path / 'missing.log') is None
    with pytest.raises(ValueError, match='node must be one of'):
        rejoin.measure_rejoin('reference_generator', 1, 0, tmp_path)
