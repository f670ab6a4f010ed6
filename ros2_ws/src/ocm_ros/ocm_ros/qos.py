"""Named QoS profiles of the ocm graph (one definition each, used by every node).

- ``LATCHED_STATE_QOS``: state that late joiners must get at once (the scene): reliable,
  transient-local, depth 1, as a latched topic.
- ``SENSOR_DATA_QOS``: high-rate measurements where the newest sample matters and a lost
  one does not (poses, images): rclpy's best-effort sensor-data profile.
- ``EPISODE_REPORT_QOS``: event reports no subscriber may miss (finished episodes).
"""
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

LATCHED_STATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)

SENSOR_DATA_QOS = qos_profile_sensor_data

#: Reports of finished episodes (learner node): reliable, the last 100 kept for a late
#: subscriber.
EPISODE_REPORT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)

__all__ = ['EPISODE_REPORT_QOS', 'LATCHED_STATE_QOS', 'SENSOR_DATA_QOS']
