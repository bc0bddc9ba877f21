"""The core's log records on a node's ROS logger.

The core stays ROS-free and logs through Python's :mod:`logging` (``backhoe_dob.*``: the
missing-kernels warning of ``core/model/kernels.py``); a node relays those records to its
own rclpy logger, so they reach ``/rosout`` and the terminal under the node's name.
"""
from __future__ import annotations

import logging

__all__ = ['CoreLogRelay', 'relay_core_logs']


class CoreLogRelay(logging.Handler):
    """Python logging records of the core (``backhoe_dob.*``: it stays ROS-free) on a
    node's ROS logger, so they reach ``/rosout`` and the node's terminal with its name.

    One severity per source line: rclpy refuses a second severity at one call site.
    """

    def __init__(self, logger) -> None:
        super().__init__()
        self.logger = logger

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
        except Exception:  # noqa: BLE001 - a bad format string must not stop the node
            self.handleError(record)
            return
        if record.levelno >= logging.ERROR:
            self.logger.error(text)
        elif record.levelno >= logging.WARNING:
            self.logger.warning(text)
        elif record.levelno >= logging.INFO:
            self.logger.info(text)
        else:
            self.logger.debug(text)


def relay_core_logs(node) -> None:
    """Relay the core's log records to `node`'s logger from now on (once per process: the
    first node asks, as the composed process's nodes share one core), at the node's own
    severity (``--log-level``)."""
    core = logging.getLogger('backhoe_dob')
    if any(isinstance(h, CoreLogRelay) for h in core.handlers):
        return
    logger = node.get_logger()
    core.addHandler(CoreLogRelay(logger))
    # rcutils' severities are Python's numbers (10 debug ... 50 fatal)
    core.setLevel(int(logger.get_effective_level()) or logging.INFO)
