"""The one place where ROS 2 messages become numpy arrays and back.

Every ``*_from_msg`` function validates the whole message and raises
:class:`MessageRejected` naming the failed check; nodes count and drop such messages
and keep their last good data. Nothing else in the project reads message fields.
"""

from fjrc_msgs_bridge.errors import MessageRejected

__all__ = ["MessageRejected"]
