"""The package is laid out and installed the way ament and `ros2 run` expect."""

import ast
import os
from pathlib import Path
import re
import stat

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from catkin_pkg.package import parse_package
import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE_PACKAGES = ['dualjoint_ros/core']
FORBIDDEN_IMPORTS = re.compile(
    r'^(rclpy|rosidl_runtime_py|builtin_interfaces|rcl_interfaces|std_msgs|sensor_msgs|'
    r'trajectory_msgs|diagnostic_msgs|rosgraph_msgs|msg_adapters)(\.|$)')


def _console_scripts():
    """Return the executable names declared in setup.py (parsed, not imported)."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'EXECUTABLES':
            return sorted(ast.literal_eval(node.value))
    raise AssertionError('setup.py has no EXECUTABLES table')


def test_package_xml_parses_without_warnings():
    warnings = []
    package = parse_package(str(ROOT / 'package.xml'), warnings=warnings)
    assert warnings == []
    assert package.package_format == 3
    assert package.name == 'dualjoint_ros'
    assert package.get_build_type() == 'ament_python'
    run_deps = {dep.name for dep in package.exec_depends}
    assert {'rclpy', 'sensor_msgs', 'trajectory_msgs', 'diagnostic_msgs'} <= run_deps


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    text = (ROOT / 'setup.cfg').read_text()
    assert 'script_dir=$base/lib/dualjoint_ros' in text
    assert 'install_scripts=$base/lib/dualjoint_ros' in text
    assert (ROOT / 'resource' / 'dualjoint_ros').is_file()


@pytest.mark.parametrize('executable', _console_scripts())
def test_executable_resolves_like_ros2_run(executable):
    """Resolve as ros2run does: package prefix from the ament index, then lib/<package>/<exe>."""
    prefix = get_package_prefix('dualjoint_ros')
    path = Path(prefix) / 'lib' / 'dualjoint_ros' / executable
    assert path.is_file(), f'{path} missing: was the package built with colcon?'
    assert path.stat().st_mode & stat.S_IXUSR
    assert os.access(path, os.X_OK)


def test_config_and_manifest_installed_in_share():
    share = Path(get_package_share_directory('dualjoint_ros'))
    assert (share / 'package.xml').is_file()
    for source in (ROOT / 'config').glob('*.yaml'):
        assert (share / 'config' / source.name).read_text() == source.read_text()


def _imports(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


@pytest.mark.parametrize('folder', PURE_PACKAGES)
def test_core_never_imports_ros(folder):
    offenders = [
        f'{path.relative_to(ROOT)} imports {name}'
        for path in sorted((ROOT / folder).rglob('*.py'))
        for name in _imports(path) if FORBIDDEN_IMPORTS.match(name)]
    assert offenders == []


def test_forbidden_import_check_catches_rclpy(tmp_path):
    sample = tmp_path / 'sample.py'
    sample.write_text('import math\nfrom rclpy.node import Node\n')
    assert [name for name in _imports(sample) if FORBIDDEN_IMPORTS.match(name)] == ['rclpy.node']
