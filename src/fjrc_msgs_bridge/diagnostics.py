"""Node counters (rejected messages, saturations, ...) on ``/diagnostics``.

diagnostic_msgs/DiagnosticArray is what ROS tools (rqt_robot_monitor, the diagnostic
aggregator) read; each node publishes one DiagnosticStatus named after itself whose
key/values are its counters and whose message is its state in a word (the controller's
supervisor mode). The run metrics take the last one of each node from the bag.
"""

from __future__ import annotations

from collections.abc import Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from fjrc_msgs_bridge.stamps import time_msg

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR


def diagnostics_msg(
    stamp_s: float, node_name: str, counters: Mapping[str, int | float], level: bytes = OK, message: str = ""
) -> DiagnosticArray:
    status = DiagnosticStatus(level=level, name=node_name, message=message, hardware_id="fjrc")
    status.values = [KeyValue(key=key, value=repr(value)) for key, value in counters.items()]
    msg = DiagnosticArray()
    msg.header.stamp = time_msg(stamp_s)
    msg.status = [status]
    return msg


def counters_from_msg(msg: DiagnosticArray) -> dict[str, dict[str, float]]:
    """``{node_name: {counter: value}}`` for every status in the message."""
    result: dict[str, dict[str, float]] = {}
    for status in msg.status:
        values = {}
        for pair in status.values:
            try:
                values[pair.key] = float(pair.value)
            except ValueError:
                continue
        result[status.name] = values
    return result


def status_messages_from_msg(msg: DiagnosticArray) -> dict[str, str]:
    """``{node_name: message}`` for every status in the message (the controller's is its mode)."""
    return {status.name: status.message for status in msg.status}
