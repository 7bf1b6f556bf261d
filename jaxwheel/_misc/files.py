"""Writing files so that an interrupted write never leaves a partial one."""

import os
import pathlib
import tempfile


def write_atomic(path: pathlib.Path, write) -> None:
    """`write(tmp)` to a temporary file next to `path`, then rename it onto `path`
    (`os.replace`): an interrupted or failing write leaves no partial file and never
    destroys an older one."""
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + path.suffix
    )
    os.close(fd)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would outlive the rename
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
