"""The ament_python packaging that ``colcon build`` and ``ros2 run`` rely on."""

import configparser
import os
import xml.etree.ElementTree as ElementTree

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

EXEC_DEPENDS = {
    'rclpy', 'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'std_msgs', 'std_srvs',
    'diagnostic_msgs', 'python3-numpy', 'python3-torch', 'python3-opencv', 'python3-yaml',
}
TEST_DEPENDS = {'ament_flake8', 'ament_pep257', 'python3-pytest'}


def _package_xml():
    return ElementTree.parse(os.path.join(REPO_ROOT, 'package.xml')).getroot()


def test_package_xml_identity():
    root = _package_xml()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == 'tcsfm_ros'
    assert root.findtext('version') == '0.1.0'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.find('maintainer').get('email')
    assert root.findtext('export/build_type') == 'ament_python'


def test_package_xml_dependencies():
    root = _package_xml()
    exec_depends = {e.text for e in root.findall('exec_depend')}
    test_depends = {e.text for e in root.findall('test_depend')}
    assert EXEC_DEPENDS <= exec_depends, sorted(EXEC_DEPENDS - exec_depends)
    assert TEST_DEPENDS <= test_depends, sorted(TEST_DEPENDS - test_depends)


def test_versions_agree():
    import tcsfm_ros
    assert tcsfm_ros.__version__ == _package_xml().findtext('version')


def test_setup_cfg_installs_scripts_for_ros2_run():
    config = configparser.ConfigParser(interpolation=None)
    config.read(os.path.join(REPO_ROOT, 'setup.cfg'))
    assert config.get('develop', 'script_dir') == '$base/lib/tcsfm_ros'
    assert config.get('install', 'install_scripts') == '$base/lib/tcsfm_ros'


def test_ament_resource_marker_exists():
    assert os.path.isfile(os.path.join(REPO_ROOT, 'resource', 'tcsfm_ros'))


def test_share_folders_are_kept():
    for folder in ('config', 'models'):
        assert os.path.isfile(os.path.join(REPO_ROOT, folder, 'README.md')), folder
