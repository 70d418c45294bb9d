"""The one atomic write: a temporary file beside the target, renamed onto it only when complete.

A crash or a kill never leaves a half-written file under the final name, and the file gets the
usual mode (0666 less the umask; `mkstemp` alone makes it 0600). Every artifact of every stage
and every saved policy is written through `atomic_path`. A folder that cannot be created or written
is a UserInputError naming the file (a one-line error in the CLI), and so is a full disk.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from sepsis_rl.errors import UserInputError

TEMPORARY_GLOB = ".*.tmp"  # the temporary folders of atomic_path; a killed writer leaves them behind
_UMASK = os.umask(0)
os.umask(_UMASK)
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


@contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds.

    The temporary file has the final name, in a hidden folder beside it: a writer that records its
    file's name (torch.save names its zip records after it) writes the same bytes every time."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserInputError(f"{path}: cannot create the folder {path.parent} ({error.strerror})") from None
    try:
        folder = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as error:
        raise UserInputError(f"{path}: cannot write in {path.parent} ({error.strerror})") from None
    temporary_path = folder / path.name
    try:
        try:
            yield temporary_path
        except OSError as error:
            if error.errno not in _DISK_FULL:
                raise
            raise UserInputError(f"{path}: cannot write it ({os.strerror(error.errno)})") from None
        os.chmod(temporary_path, 0o666 & ~_UMASK)
        try:
            os.replace(temporary_path, path)
        except OSError as error:  # e.g. a folder of that name
            raise UserInputError(f"{path}: cannot write it ({error.strerror})") from None
    finally:
        shutil.rmtree(folder, ignore_errors=True)
