"""The robot wire protocol: versioned messages, encode/decode, no pickle.

One request, one reply, each a single ZeroMQ frame holding a msgpack map.
numpy arrays travel as ``{"__nd__": [dtype, shape, raw bytes]}`` (numeric
dtypes only), so nothing on the wire can run code when decoded.

Request::

    {"v": PROTOCOL_VERSION, "id": int, "cmd": str, "deadline": unix time s,
     "args": {...}}

``deadline`` is in the server's clock: the client estimates the offset from its
``hello`` (whose deadline is not checked) and the reply's ``t_recv`` / ``t_send``,
so the two machines' clocks need not agree. A request that arrives after its
deadline, or claims one far in the future, is refused without being executed.

Reply::

    {"v": PROTOCOL_VERSION, "id": int, "status": ok|clipped|reflex|error,
     "code": str (why, for status error), "error": str, "state": {...} | None,
     "t_recv": server time on arrival, "t_send": server time when sent}

Commands and their ``args``:

- ``hello``: ``version``, ``config_hash``, ``client`` (a name). Opens a session;
  refused (``error``, code ``version``, ``config`` or ``busy``) on a mismatch
  or when another client holds the robot. The reply's state carries the
  server's ``config`` and a ``boot`` id (a new id = a restarted server).
- ``bye``: ends the session (the robot holds its pose).
- ``state``: the robot state.
- ``move``: ``pose`` float64 [7] (x, y, z, qx, qy, qz, qw; metres, base frame),
  ``gripper`` float in [-1, 1] (-1 open, +1 closed) and ``ttl_s``: the command
  is valid that long; with no newer command the server holds the pose.
- ``reset``: ``seed`` (int or None): go to the start pose (sim: a new episode).
- ``recover``: clear a reflex / error state; the commanded pose becomes the
  measured one.
- ``set_gains``: ``translational`` (N/m) and ``rotational`` (Nm/rad) stiffness.
- ``stop``: hold the current pose and refuse moves until ``recover``.

A state is a map: ``pose`` [7], ``gripper`` (finger opening, m), ``frames``
uint8 [2, H, W, 3] or None, ``success`` bool or None (sim), ``held`` bool,
``time`` (server clock).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import msgpack
import numpy as np

from latentnn.errors import LatentnnError

PROTOCOL_VERSION = 1
COMMANDS = ("hello", "bye", "state", "move", "reset", "recover", "set_gains", "stop")
STATUSES = ("ok", "clipped", "reflex", "error")
#: refuse (not allocate) anything larger: two 256 px frames are 0.4 MB
MAX_MESSAGE_BYTES = 16 * 2**20
_ARRAY_KEY = "__nd__"
_KINDS = "biuf"  # bool, signed/unsigned int, float: no object or string arrays


class ProtocolError(LatentnnError):
    """A message that is not valid under this protocol."""


def _pack_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in _KINDS:
            raise ProtocolError(f"cannot send a numpy array of dtype {obj.dtype}")
        arr = np.ascontiguousarray(obj)
        return {_ARRAY_KEY: [arr.dtype.str, list(arr.shape), arr.tobytes()]}
    if isinstance(obj, np.generic):
        return obj.item()
    raise ProtocolError(f"cannot send a {type(obj).__name__}")


def _unpack_hook(obj: dict) -> Any:
    if _ARRAY_KEY not in obj:
        return obj
    try:
        dtype_str, shape, data = obj[_ARRAY_KEY]
        dtype = np.dtype(dtype_str)
        shape = tuple(int(s) for s in shape)
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"malformed array field: {exc}") from exc
    if dtype.kind not in _KINDS or dtype.hasobject:
        raise ProtocolError(f"refused array dtype {dtype_str!r}")
    if any(s < 0 for s in shape) or int(np.prod(shape)) * dtype.itemsize != len(data):
        raise ProtocolError(f"array of shape {shape} does not match its {len(data)} bytes")
    # copy: frombuffer would keep the message alive and be read-only
    return np.frombuffer(data, dtype=dtype).reshape(shape).copy()


def encode(msg: dict[str, Any]) -> bytes:
    """One message -> bytes (msgpack; arrays as raw bytes)."""
    data = msgpack.packb(msg, default=_pack_default, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    return data


def decode(data: bytes) -> dict[str, Any]:
    """bytes -> one message; ProtocolError on anything malformed."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        msg = msgpack.unpackb(data, object_hook=_unpack_hook, raw=False, strict_map_key=True)
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types on bad input
        raise ProtocolError(f"undecodable message ({type(exc).__name__}: {exc})") from exc
    if not isinstance(msg, dict):
        raise ProtocolError(f"a message must be a map, got {type(msg).__name__}")
    return msg


def make_request(req_id: int, cmd: str, deadline: float, **args: Any) -> dict[str, Any]:
    if cmd not in COMMANDS:
        raise ProtocolError(f"unknown command {cmd!r}: one of {', '.join(COMMANDS)}")
    return {
        "v": PROTOCOL_VERSION,
        "id": int(req_id),
        "cmd": cmd,
        "deadline": float(deadline),
        "args": args,
    }


def check_request(msg: dict[str, Any]) -> tuple[int, str, float, dict[str, Any]]:
    """(id, cmd, deadline, args) of a decoded request, or ProtocolError."""
    try:
        req_id, cmd, deadline = int(msg["id"]), str(msg["cmd"]), float(msg["deadline"])
        args = msg.get("args") or {}
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ProtocolError(f"malformed request: {exc!r}") from exc
    if cmd not in COMMANDS:
        raise ProtocolError(f"unknown command {cmd!r}")
    if not isinstance(args, dict):
        raise ProtocolError("request args must be a map")
    return req_id, cmd, deadline, args


def make_reply(
    req_id: int,
    status: str,
    state: dict[str, Any] | None = None,
    *,
    code: str = "",
    error: str = "",
    t_recv: float = 0.0,
    t_send: float = 0.0,
) -> dict[str, Any]:
    if status not in STATUSES:
        raise ProtocolError(f"unknown status {status!r}")
    return {
        "v": PROTOCOL_VERSION,
        "id": int(req_id),
        "status": status,
        "code": code,
        "error": error,
        "state": state,
        "t_recv": t_recv,
        "t_send": t_send,
    }


def shared_config(limits: dict[str, Any], image_size: int, sim: str) -> dict[str, Any]:
    """The settings client and server must agree on (both build it with this; its hash
    is compared in ``hello``): the safety limits, the image size, the simulated task."""
    return {
        "protocol": PROTOCOL_VERSION,
        "limits": limits,
        "image_size": int(image_size),
        "sim": sim,
    }


def config_hash(config: dict[str, Any]) -> str:
    """Short hash of the settings both ends must agree on (safety box, images)."""
    text = json.dumps(config, sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:12]
