"""ament_python build of ocm_learner (console scripts go to lib/<package>)."""
from setuptools import find_packages, setup

package_name = 'ocm_learner'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['**/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ocm developers',
    maintainer_email='dev@example.com',
    description=('The gymnasium env over any skill backend, the learners, training and '
                 'evaluation, and the reward node.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ocm_learn = ocm_learner.cli:main',
            'reward_node = ocm_learner.reward_node:main',
            'learner_node = ocm_learner.learner_node:main',
        ],
    },
)
