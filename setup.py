"""Build script for the tcsfm_ros ament_python package."""

from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'tcsfm_ros'


def share_files(folder):
    """Return the plain files directly in ``folder``; none when it is missing or empty."""
    return sorted(path for path in glob(os.path.join(folder, '*')) if os.path.isfile(path))


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', share_files('config')),
        ('share/' + package_name + '/launch', share_files('launch')),
        ('share/' + package_name + '/models', share_files('models')),
    ],
    python_requires='>=3.11',
    install_requires=[
        'torch>=2.1',
        'numpy',
        'opencv-python-headless',
        'pillow',  # the authors' preprocessing: LANCZOS resize and the JPEG round trip
        'pyyaml',
        'rosbags>=0.10',  # ROS 1 / ROS 2 bag I/O without a ROS install
        'mcap>=1.1',      # streaming MCAP reads that recover the chunks of a truncated bag
        'tqdm',
        'tensorboard',  # training scalars and image panels (torch.utils.tensorboard)
        'matplotlib',  # experiment plots and loss curves
    ],
    extras_require={
        'ros': [
            'ros-rclpy',
            'ros-sensor-msgs',
            'ros-nav-msgs',
            'ros-geometry-msgs',
            'ros-std-msgs',
            'ros-std-srvs',
            'ros-diagnostic-msgs',
            'ros-rmw-fastrtps-cpp',
        ],
        # Inference backends of inference.backend (tcsfm_ros/core/backends.py); torch.onnx's
        # exporter needs the onnx package.
        'onnx': ['onnx', 'onnxruntime'],
        'openvino': ['onnx', 'openvino'],
        'dev': [
            'pytest',
            'ament-lint-flake8',
            'ament-lint-pep257',
            'flake8-builtins',
            'flake8-comprehensions',
            'flake8-docstrings',
            'flake8-import-order',
            'flake8-quotes',
            # Test-only: ATE/RPE are checked against evo on the same trajectories.
            'evo==1.38.1',
            # A real colcon build of the package in a test workspace (test/test_colcon.py).
            'colcon-core',
            'colcon-python-setup-py',
            'colcon-ros',
            'ros-ament-package',
        ],
    },
    zip_safe=True,
    maintainer='tcsfm_ros maintainers',
    maintainer_email='tcsfm_ros@example.com',
    description='Tightly-coupled self-supervised structure from motion as a ROS 2 '
                'visual-odometry node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'tcsfm = tcsfm_ros.cli.main:main',
            'vo_node = tcsfm_ros.ros.vo_node_main:main',
        ],
    },
)
