"""Policy files and PolicyUpdates made by hand for the tests (hdsac writes the real ones: `hdsac
policy init`, the learner): safetensors bytes of float32 numpy arrays, and back.

Only what the tests need to build inputs: the bridge itself never parses these bytes, the
extension module does (train/src/policy_file.rs)."""

import json
import struct
from typing import Dict, Optional, Tuple

import numpy as np

#: `format` of an initial-policy file (train/src/policy_file.rs POLICY_FORMAT).
FORMAT = "hdsac-policy/1"


def write_safetensors(tensors: Dict[str, np.ndarray], metadata: Optional[Dict[str, str]] = None,
                      dtype: str = "F32") -> bytes:
    """safetensors bytes of `tensors` (as little-endian float32; `dtype` only names them, so a
    test can say F16 for float32 data)."""
    header: Dict[str, object] = {}
    if metadata:
        header["__metadata__"] = dict(metadata)
    chunks, at = [], 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name], dtype="<f4")
        raw = a.tobytes()
        header[name] = dict(dtype=dtype, shape=list(a.shape), data_offsets=[at, at + len(raw)])
        chunks.append(raw)
        at += len(raw)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    return struct.pack("<Q", len(h)) + h + b"".join(chunks)


def read_safetensors(data: bytes) -> Tuple[Dict[str, np.ndarray], Dict[str, str]]:
    """(float32 tensors by name, metadata) of the F32 safetensors hdsac writes (no checks: the
    tests read only hdsac's own files)."""
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = header.pop("__metadata__", None) or {}
    body = data[8 + n :]
    tensors = {
        name: np.frombuffer(body[t["data_offsets"][0] : t["data_offsets"][1]], dtype="<f4")
        .astype(np.float32)
        .reshape(t["shape"])
        for name, t in header.items()
    }
    return tensors, meta


def policy_metadata(obs_dim: int, action_dim: int, algorithm: str, config: dict) -> Dict[str, str]:
    """The metadata of an initial-policy file: the module rebuilds `algorithm` from `config`
    (keys left out take the algorithm's defaults) and checks the tensors against it."""
    return dict(format=FORMAT, algorithm=algorithm, obs_dim=str(obs_dim), action_dim=str(action_dim),
                config=json.dumps(config))
