"""Importing pylsl with the right liblsl configuration.

liblsl reads its configuration once, at its first use, from the file named by the LSLAPICFG environment
variable (else lsl_api.cfg in the working directory, ~/lsl_api/ or /etc/lsl_api/). An LSLAPICFG already in the
environment is honoured as it is; `--lsl-config FILE` sets it before pylsl is imported. Tests use a file that
keeps discovery on this machine (tests/data/lsl/lsl_api.cfg).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path


class LslUnavailable(RuntimeError):
    """pylsl (or its bundled liblsl) cannot be loaded."""


def import_pylsl(config: str | os.PathLike | None = None):
    """pylsl, after pointing LSLAPICFG at `config` (if given). Raises LslUnavailable with the install hint."""
    if config is not None:
        path = Path(config)
        if not path.is_file():
            raise LslUnavailable(f"LSL configuration {path}: no such file")
        if "pylsl" in sys.modules and os.environ.get("LSLAPICFG") != str(path.resolve()):
            # liblsl may already have read another configuration; say so rather than pretend
            print(f"actseg bridge: pylsl was imported before --lsl-config {path} could apply", file=sys.stderr)
        os.environ["LSLAPICFG"] = str(path.resolve())
    try:
        import pylsl
    except (ImportError, RuntimeError, OSError) as exc:   # pylsl raises RuntimeError when liblsl is missing
        raise LslUnavailable(f"the LSL bridge needs pylsl, an optional extra: pip install 'actseg[lsl]' ({exc})") \
            from None
    return pylsl
