"""The members of an SB3 zip, checked before SB3 reads any: which names may be there, how large
they may be, and that every ``*.pth`` is what ``torch.save`` writes and holds tensors only.

SB3's ``load`` reads every ``*.pth`` member into memory before it looks at the names, and
``torch.load`` inflates a compressed record of a ``*.pth`` whole: a 132 kB zip whose inner
record inflates to 4.8 GB, or twenty extra ``*.pth`` members of 200 MB each, exhausted memory
before either was refused. ``torch.save`` writes its records stored (uncompressed), so a
``*.pth`` holds no more bytes than its own size; any other is refused.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path
from typing import Any

from ut3_gym.agents.sb3.refs import MalformedModelError, UnsafeModelError

MEMBER_MAX_BYTES = {"data": 16 << 20, ".pth": 256 << 20}
"""[bytes] Largest ``data`` member and ``*.pth`` member of an SB3 zip read (declared sizes,
checked before reading; the shipped models' are a few hundred kB)."""
PTH_TOTAL_MAX_BYTES = 256 << 20
"""[bytes] All ``*.pth`` members together (declared sizes)."""
PTH_NAMES = frozenset({"policy.pth", "pytorch_variables.pth", "policy.optimizer.pth",
                       "actor.optimizer.pth", "critic.optimizer.pth",
                       "ent_coef_optimizer.pth"})  # fmt: skip
"""The ``*.pth`` members SB3's algorithms save (their ``_get_torch_save_params``)."""
TORCH_VARIABLES = frozenset({"log_ent_coef", "ent_coef_tensor"})
"""The tensors an SB3 ``pytorch_variables.pth`` may hold (SAC's entropy coefficient; the
other algorithms save none): loading sets each, by name, onto the model."""


def member(archive: zipfile.ZipFile, name: str, path: Path) -> bytes:
    """A zip member's bytes, refused when its declared size is past its bound."""
    cap = MEMBER_MAX_BYTES["data" if name == "data" else ".pth"]
    size = archive.getinfo(name).file_size
    if size > cap:
        raise UnsafeModelError(f"model {path}: {name} declares {size} bytes; at most {cap}")
    return archive.read(name)


def _check_records(blob: bytes, name: str, path: Path) -> None:
    """``blob`` (a ``*.pth``) is a ``torch.save`` zip whose records are stored, not
    compressed, and declare no more bytes than the file holds."""
    try:
        infos = zipfile.ZipFile(io.BytesIO(blob)).infolist()
    except zipfile.BadZipFile:
        raise MalformedModelError(
            f"model {path}: {name} is not in torch.save's zip format (a legacy or crafted "
            "file): refused"
        ) from None
    packed = [i.filename for i in infos if i.compress_type != zipfile.ZIP_STORED]
    if packed:
        raise MalformedModelError(
            f"model {path}: {name} holds compressed records ({packed[0]}), which torch.save "
            "never writes and loading would inflate whole: refused"
        )
    declared = sum(i.file_size for i in infos)
    if declared > len(blob):
        raise MalformedModelError(
            f"model {path}: {name} declares {declared} bytes of records in {len(blob)} bytes"
        )


def _check_dtypes(state: dict[Any, Any], path: Path) -> None:
    """A policy's weights are float32 tensors, as SB3 writes them (a count such as BatchNorm's
    ``num_batches_tracked`` may be an integer): int64 or float16 weights had been cast into the
    network silently."""
    import torch

    bad = [
        f"{name} ({t.dtype})"
        for name, t in state.items()
        if isinstance(t, torch.Tensor)
        and t.dtype != torch.float32
        and not (str(name).endswith("num_batches_tracked") and not t.is_floating_point())
    ]
    if bad:
        raise MalformedModelError(
            f"model {path}: policy.pth holds {bad[:3]}; valid: float32 weights, as SB3 saves them"
        )


def check_members(path: Path) -> None:
    """Every ``*.pth`` of the zip is one SB3 saves (:data:`PTH_NAMES`), all of them together
    within :data:`PTH_TOTAL_MAX_BYTES`, and each loads with ``torch.load(weights_only=True)``
    (whatever the installed SB3 does): stored records of tensors and plain containers only.

    Raises:
        UnsafeModelError: naming the file and the member (:class:`MalformedModelError` for a
            member SB3 never writes).
    """
    import torch

    with zipfile.ZipFile(path) as archive:
        pth = [i for i in archive.infolist() if i.filename.endswith(".pth")]
        unknown = sorted(i.filename for i in pth if i.filename not in PTH_NAMES)
        if unknown:
            raise MalformedModelError(
                f"model {path}: {unknown[:3]} are no members SB3 saves; valid *.pth names: "
                f"{sorted(PTH_NAMES)}"
            )
        total = sum(i.file_size for i in pth)
        if total > PTH_TOTAL_MAX_BYTES:
            raise UnsafeModelError(
                f"model {path}: its *.pth members declare {total} bytes; at most "
                f"{PTH_TOTAL_MAX_BYTES} in all"
            )
        for info in pth:
            blob = member(archive, info.filename, path)
            _check_records(blob, info.filename, path)
            try:
                loaded = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
            except pickle.UnpicklingError as err:
                first = str(err).strip().splitlines()[0]
                raise UnsafeModelError(
                    f"model {path}: {info.filename} holds more than tensors ({first}); if you "
                    "trust the file, set `trusted = true` in its entry"
                ) from err
            if info.filename == "policy.pth" and isinstance(loaded, dict):
                _check_dtypes(loaded, path)
            if info.filename == "pytorch_variables.pth":  # SB3 sets each onto the model
                names = sorted(map(str, loaded)) if isinstance(loaded, dict) else [repr(loaded)]
                if not (isinstance(loaded, dict) and set(names) <= TORCH_VARIABLES):
                    raise MalformedModelError(
                        f"model {path}: pytorch_variables.pth holds {names[:3]}; SB3 saves "
                        f"only {sorted(TORCH_VARIABLES)} there (none for a2c, dqn or ppo), "
                        "and loading would set each onto the model"
                    )
