#!/usr/bin/env python3
"""Read a PyTorch checkpoint (torch.save's zip format) without PyTorch: the zip archive, its
pickle (with only the globals a weights-only load allows: tensors rebuilt from storages,
OrderedDict) and each tensor's storage as a numpy array. A second reader for the files
opal-train export writes, and for checkpoints written by PyTorch itself.

Usage: read_pytorch.py FILE [--key model_state_dict] [--json]
  prints one line per tensor (name, dtype, shape), or with --json a JSON object of
  {name: {"dtype", "shape", "sha256" of the C-order little-endian bytes}} and the scalars.
"""
import argparse
import collections
import hashlib
import json
import pickle
import sys
import zipfile

import numpy as np

STORAGES = {"FloatStorage": "<f4", "DoubleStorage": "<f8", "HalfStorage": "<f2", "LongStorage": "<i8",
            "IntStorage": "<i4", "ShortStorage": "<i2", "CharStorage": "i1", "ByteStorage": "u1", "BoolStorage": "?"}


class Storage:
    def __init__(self, name):
        self.name = name


def rebuild_tensor(storage, offset, shape, stride, requires_grad=False, hooks=None, *rest):
    a = storage
    if not shape:
        return a[offset].copy()
    item = a.itemsize
    return np.lib.stride_tricks.as_strided(a[offset:], shape=shape, strides=[s * item for s in stride]).copy()


class Unpickler(pickle.Unpickler):
    def __init__(self, f, archive, prefix):
        super().__init__(f)
        self.archive, self.prefix = archive, prefix

    def find_class(self, module, name):
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return rebuild_tensor
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if module == "torch" and name in STORAGES:
            return Storage(name)
        raise pickle.UnpicklingError(f"global {module}.{name} is not allowed in a weights-only load")

    def persistent_load(self, pid):
        kind, storage, key, location, numel = pid
        assert kind == "storage", pid
        data = self.archive.read(f"{self.prefix}/data/{key}")
        a = np.frombuffer(data, dtype=STORAGES[storage.name])
        assert a.size == numel, (key, a.size, numel)
        return a


def load(path):
    with zipfile.ZipFile(path) as z:
        pkl = next(n for n in z.namelist() if n.endswith("/data.pkl"))
        prefix = pkl[: -len("/data.pkl")]
        with z.open(pkl) as f:
            return Unpickler(f, z, prefix).load()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("file")
    ap.add_argument("--key", help="the dict entry holding the state dict (default: model_state_dict, "
                    "state_dict, or the file's own dict)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    obj = load(a.file)
    key = a.key or next((k for k in ("model_state_dict", "state_dict") if k in obj), None)
    sd = obj[key] if key else obj
    scalars = {k: v for k, v in obj.items() if key and k != key and isinstance(v, (int, float))}
    if a.json:
        out = {name: {"dtype": str(t.dtype), "shape": list(t.shape),
                      "sha256": hashlib.sha256(np.ascontiguousarray(t).astype(t.dtype.newbyteorder("<")).tobytes()).hexdigest()}
               for name, t in sd.items()}
        json.dump({"tensors": out, "scalars": {k: (None if v != v else v) for k, v in scalars.items()}}, sys.stdout)
    else:
        for name, t in sd.items():
            print(name, t.dtype, list(t.shape))
        print(f"{len(sd)} tensors; {scalars}", file=sys.stderr)


if __name__ == "__main__":
    main()
