"""ament_python build of backhoe_dob (also installable with plain pip)."""
import hashlib
from glob import glob
from pathlib import Path

from setuptools import Extension, find_packages, setup

package_name = 'backhoe_dob'

NODES = [
    'plant_node',
    'trajectory_node',
    'controller_node',
    'observer_node',
    'recorder_node',
    'replay_node',
    'haptic_bridge_node',
    'frontend_node',
]

# The compiled dynamics kernels (backhoe_dob/core/model/_kernels.c): plain C against the Python
# headers, no other build dependency.  -ffp-contract=off keeps the fused offline loop and
# the objects the nodes call bit-for-bit equal (no FMA contraction in one copy only).
# The source's hash goes into the build, so a source tree whose C changed (a merge, a pull)
# but was not rebuilt is told so instead of running an old layout.
KERNELS_C = Path(__file__).resolve().parent / 'backhoe_dob' / 'core' / 'model' / '_kernels.c'
KERNELS = Extension(
    f'{package_name}.core.model._kernels',
    sources=['backhoe_dob/core/model/_kernels.c'],
    define_macros=[('KERNELS_SOURCE_HASH',
                    '"%s"' % hashlib.sha256(KERNELS_C.read_bytes()).hexdigest()[:16])],
    extra_compile_args=['-O2', '-ffp-contract=off', '-fno-fast-math'],
    libraries=['m'],
)

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.urdf')
         + glob('config/*.xml')),
        ('share/' + package_name + '/config/presets', glob('config/presets/*.yaml')),
        ('share/' + package_name + '/config/foxglove', glob('config/foxglove/*')),  # layout
    ],
    package_data={package_name: ['web/*']},
    install_requires=['setuptools'],
    ext_modules=[KERNELS],
    zip_safe=False,
    maintainer='backhoe_dob maintainers',
    maintainer_email='maintainers@backhoe-dob.org',
    description='Disturbance observer-assisted computed-torque control of a robotic backhoe',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        # backhoe_dob.nodes.entry takes SIGINT/SIGTERM before the node's heavy imports
        'console_scripts': [f'{n} = {package_name}.nodes.entry:{n}'
                            for n in NODES + ['composed_node']]
        + ['backhoe-dob = backhoe_dob.cli:main'],
    },
)
