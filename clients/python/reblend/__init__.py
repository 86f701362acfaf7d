"""reblend: the Python client of reblendd (iceoryx2 shared memory).

    import reblend
    d = reblend.Daemon("default")
    d.load("/path/to/model.json"); d.state([0.8, 0.6]); d.start(); print(d.status())
"""

from ._schema import SCHEMA, CommandCode, FaultCode, RejectReason, ReplyCode, State
from .client import (
    ANSWER_TIMEOUT,
    LOAD_TIMEOUT,
    RESEND_AFTER,
    Busy,
    Daemon,
    LastFault,
    NotAnswering,
    NotRunning,
    ReblendError,
    Refused,
    Rejected,
    Status,
    StreamResult,
    TypeMismatch,
    Weight,
    next_request_id,
)

__all__ = [
    "ANSWER_TIMEOUT",
    "LOAD_TIMEOUT",
    "RESEND_AFTER",
    "SCHEMA",
    "Busy",
    "CommandCode",
    "Daemon",
    "FaultCode",
    "LastFault",
    "NotAnswering",
    "NotRunning",
    "ReblendError",
    "Refused",
    "Rejected",
    "RejectReason",
    "ReplyCode",
    "State",
    "Status",
    "StreamResult",
    "TypeMismatch",
    "Weight",
    "next_request_id",
]
