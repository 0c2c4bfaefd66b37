"""MAVLink message ids the rest of the product names (stream requests, frame filters).

Taken from pymavlink's common dialect, so code outside ``pmpc_offboard.link`` never imports
pymavlink to name a message.
"""

from __future__ import annotations

from typing import Final

from pymavlink.dialects.v20 import common as mavlink

HEARTBEAT: Final = int(mavlink.MAVLINK_MSG_ID_HEARTBEAT)
ATTITUDE: Final = int(mavlink.MAVLINK_MSG_ID_ATTITUDE)
ATTITUDE_QUATERNION: Final = int(mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)
LOCAL_POSITION_NED: Final = int(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
ODOMETRY: Final = int(mavlink.MAVLINK_MSG_ID_ODOMETRY)
EXTENDED_SYS_STATE: Final = int(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
SET_ATTITUDE_TARGET: Final = int(mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET)
SET_POSITION_TARGET_LOCAL_NED: Final = int(mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED)
ATTITUDE_TARGET: Final = int(mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET)
POSITION_TARGET_LOCAL_NED: Final = int(mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED)
