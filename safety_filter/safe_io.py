"""Reading and writing files that fail closed: regular files only, bounded sizes, atomic outputs.

Every loader of the project (env and filter YAML configs, sweep files, calibration and policy
JSON, policy ``.npz`` weights) reads through :func:`read_regular_bytes`, so that:

- only a **regular file** is read: a directory, a FIFO, a socket or a device (a symlink to
  ``/dev/zero``, say) is refused. The file is opened with ``O_NONBLOCK`` (a FIFO without a writer
  cannot block the open) and checked with ``fstat`` on the opened descriptor, i.e. after every
  symlink is resolved, so a swap between the check and the read cannot slip another file in;
- at most ``max_bytes`` are read (:data:`MAX_TEXT_BYTES` = 16 MiB for text): a larger file is
  refused before it is read, and one that grows while being read is refused once it passes the
  cap;
- parsed structures are at most :data:`MAX_DEPTH` (64) levels deep (JSON and YAML), so no later
  recursive walk of them can raise ``RecursionError``; JSON objects and YAML mappings may not
  repeat a key; YAML **anchors and aliases are refused** (no shipped file uses them, and aliases
  are how a 1 KB file expands to gigabytes: the "billion laughs"); JSON's ``NaN`` and
  ``Infinity`` are refused unless asked for.

Every refusal is a ``ValueError`` whose message starts with what was read (``what``, e.g.
``"config file '/x.yaml'"``), so a command line prints it as one ``error: ...`` line.

Outputs are written by :func:`write_atomic` / :func:`atomic_output`: into a new temporary file in
the target's folder (``O_CREAT | O_EXCL``, so it never opens an existing path, a symlink
included), then ``os.replace``'d onto the target. A reader never sees half a file, a kill mid-write
leaves the old file, and a symlink planted at the target path is replaced by the new file (the
link itself, never what it points to). A directory at the target path is refused.

This module imports only the standard library (and ``yaml`` when YAML is read).
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: Largest text file (YAML, JSON) any loader reads, in bytes (16 MiB).
MAX_TEXT_BYTES = 16 * 2**20
#: Deepest nesting of lists and mappings a loaded JSON or YAML document may have.
MAX_DEPTH = 64

_CHUNK = 1 << 20


def _name(path: str | os.PathLike[str]) -> str:
    return repr(os.fspath(path))


def _kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return kind
    return "not a regular file"


def read_regular_bytes(
    path: str | os.PathLike[str], *, what: str | None = None, max_bytes: int = MAX_TEXT_BYTES
) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` of them.

    Args:
        path: the file (symlinks are followed; what they lead to must be a regular file).
        what: how messages name the file (default: ``"file '<path>'"``).
        max_bytes: the size cap; a larger file is refused before it is read.

    Raises:
        ValueError: naming ``what``: the file does not exist or cannot be opened, is a
            directory, a FIFO, a device or a socket, or is larger than ``max_bytes``.
    """
    where = what or f"file {_name(path)}"
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0)
    flags |= getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise ValueError(f"{where} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"{where} is a directory, not a regular file") from None
    except (OSError, TypeError, ValueError) as exc:  # TypeError/ValueError: a bad path object
        raise ValueError(f"{where} cannot be opened: {getattr(exc, 'strerror', None) or exc}"
                         ) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{where} is {_kind(st.st_mode)}, not a regular file")
        if st.st_size > max_bytes:
            raise ValueError(f"{where} is larger than {max_bytes} bytes ({st.st_size} bytes)")
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(_CHUNK, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:
                raise ValueError(f"{where} grew past the limit of {max_bytes} bytes while read")
        return b"".join(chunks)
    except OSError as exc:
        raise ValueError(f"{where} cannot be read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def read_text(
    path: str | os.PathLike[str], *, what: str | None = None, max_bytes: int = MAX_TEXT_BYTES
) -> str:
    """:func:`read_regular_bytes` decoded as UTF-8 (a BOM is dropped); ``ValueError`` if not."""
    where = what or f"file {_name(path)}"
    data = read_regular_bytes(path, what=where, max_bytes=max_bytes)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where} is not UTF-8 text: {exc}") from None


def check_depth(value: Any, *, what: str = "data", max_depth: int = MAX_DEPTH) -> Any:
    """``value`` if its lists/tuples/dicts nest at most ``max_depth`` deep, else ``ValueError``.

    Iterative (no recursion), linear in the number of containers; a scalar has depth 0, ``[]``
    depth 1. Containers seen twice (a self-referencing list) are refused as too deep.
    """
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Any = item.values()
        elif isinstance(item, (list, tuple)):
            children = item
        else:
            continue
        depth += 1
        if depth > max_depth:
            raise ValueError(f"{what} nests lists/objects deeper than {max_depth} levels")
        stack.extend((c, depth) for c in children if isinstance(c, (dict, list, tuple)))
    return value


class _Refused(ValueError):
    """A JSON document the hooks refuse (a repeated key, NaN)."""


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _Refused(f"key {key!r} appears twice in one JSON object")
        out[key] = value
    return out


def _no_constant(name: str) -> None:
    raise _Refused(f"{name} is not allowed (not a finite number)")


def _finite_float(text: str) -> float:
    value = float(text)
    if value in (float("inf"), float("-inf")):
        raise _Refused(f"{text} overflows to infinity (not a finite number)")
    return value


def parse_json(
    text: str | bytes,
    *,
    what: str = "JSON",
    max_depth: int = MAX_DEPTH,
    unique_keys: bool = True,
    allow_nan: bool = False,
) -> Any:
    """``json.loads(text)`` that fails closed: ``ValueError`` naming ``what`` on any problem.

    Refuses invalid JSON (with line and column), nesting deeper than ``max_depth``, a key
    repeated in one object (``unique_keys``) and ``NaN`` / ``Infinity`` / a number that
    overflows to infinity such as ``1e400`` (unless ``allow_nan``).
    """
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise ValueError(f"{what} is not UTF-8 text: {exc}") from None
    kwargs: dict[str, Any] = {}
    if unique_keys:
        kwargs["object_pairs_hook"] = _unique_pairs
    if not allow_nan:
        kwargs["parse_constant"] = _no_constant
        kwargs["parse_float"] = _finite_float
    try:
        data = json.loads(text, **kwargs)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} is not valid JSON: {exc.msg} at line {exc.lineno}, column "
                         f"{exc.colno}") from None
    except _Refused as exc:
        raise ValueError(f"{what} is not valid JSON: {exc}") from None
    except RecursionError:
        raise ValueError(f"{what} nests lists/objects deeper than {max_depth} levels") from None
    except (ValueError, MemoryError) as exc:  # e.g. an integer with too many digits
        raise ValueError(f"{what} cannot be parsed: {exc}") from None
    return check_depth(data, what=what, max_depth=max_depth)


def load_json(
    path: str | os.PathLike[str],
    *,
    what: str | None = None,
    max_bytes: int = MAX_TEXT_BYTES,
    max_depth: int = MAX_DEPTH,
    unique_keys: bool = True,
    allow_nan: bool = False,
) -> Any:
    """Read the regular file ``path`` (:func:`read_text`) and :func:`parse_json` it."""
    where = what or f"JSON file {_name(path)}"
    text = read_text(path, what=where, max_bytes=max_bytes)
    return parse_json(text, what=where, max_depth=max_depth, unique_keys=unique_keys,
                      allow_nan=allow_nan)


def _safe_loader(max_depth: int) -> Any:
    """A ``yaml.SafeLoader`` subclass refusing aliases, anchors, deep nesting and repeated keys."""
    import yaml
    from yaml.events import AliasEvent, CollectionStartEvent, ScalarEvent

    class _Loader(yaml.SafeLoader):
        _depth = 0

        def compose_node(self, parent: Any, index: Any) -> Any:
            event = self.peek_event()
            if isinstance(event, AliasEvent):
                raise yaml.composer.ComposerError(
                    None, None, f"aliases (*{event.anchor}) are not allowed", event.start_mark)
            if isinstance(event, (ScalarEvent, CollectionStartEvent)) and event.anchor:
                raise yaml.composer.ComposerError(
                    None, None, f"anchors (&{event.anchor}) are not allowed", event.start_mark)
            if isinstance(event, CollectionStartEvent):
                self._depth += 1
                if self._depth > max_depth:
                    raise yaml.composer.ComposerError(
                        None, None, f"lists/mappings nest deeper than {max_depth} levels",
                        event.start_mark)
                try:
                    return super().compose_node(parent, index)
                finally:
                    self._depth -= 1
            return super().compose_node(parent, index)

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, yaml.MappingNode):
                seen: set[Any] = set()
                for key_node, _ in node.value:
                    if isinstance(key_node, yaml.ScalarNode):
                        key = (key_node.tag, key_node.value)
                        if key in seen:
                            raise yaml.constructor.ConstructorError(
                                None, None, f"key {key_node.value!r} appears twice in one mapping",
                                key_node.start_mark)
                        seen.add(key)
            return super().construct_mapping(node, deep=deep)

    return _Loader


def parse_yaml(text: str | bytes, *, what: str = "YAML", max_depth: int = MAX_DEPTH) -> Any:
    """``yaml.safe_load(text)`` that fails closed: ``ValueError`` naming ``what`` on any problem.

    Refuses invalid YAML (with its line), anchors and aliases, nesting deeper than
    ``max_depth``, a key repeated in one mapping, more than one document and values the safe
    loader cannot build (Python tags, an integer of too many digits).
    """
    import yaml

    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise ValueError(f"{what} is not UTF-8 text: {exc}") from None
    loader = _safe_loader(max_depth)(text)
    try:
        data = loader.get_single_data()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ValueError(f"{what} is not valid YAML{at}: {problem}") from None
    except RecursionError:
        raise ValueError(f"{what} nests lists/mappings deeper than {max_depth} levels") from None
    except (ValueError, TypeError, OverflowError, MemoryError) as exc:
        raise ValueError(f"{what} holds a value that cannot be read: {exc}") from None
    finally:
        loader.dispose()
    return check_depth(data, what=what, max_depth=max_depth)


def load_yaml(
    path: str | os.PathLike[str],
    *,
    what: str | None = None,
    max_bytes: int = MAX_TEXT_BYTES,
    max_depth: int = MAX_DEPTH,
) -> Any:
    """Read the regular file ``path`` (:func:`read_text`) and :func:`parse_yaml` it.

    An empty file gives ``None``.
    """
    where = what or f"YAML file {_name(path)}"
    text = read_text(path, what=where, max_bytes=max_bytes)
    return parse_yaml(text, what=where, max_depth=max_depth)


# --- outputs ---------------------------------------------------------------------------------


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_output_path(path: str | os.PathLike[str], *, what: str | None = None) -> Path:
    """``path`` as a :class:`Path` if a file may be written there: not a directory.

    A symlink at ``path`` is fine (:func:`write_atomic` replaces the link, never its target),
    unless it points to a directory.

    Raises:
        ValueError: ``path`` is a directory (or a symlink to one).
    """
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{what or f'output {_name(path)}'} is a directory; give a file name")
    return target


@contextlib.contextmanager
def atomic_output(
    path: str | os.PathLike[str], mode: str = "w", *, what: str | None = None,
    newline: str | None = None,
) -> Iterator[IO[Any]]:
    """Open a new temporary file beside ``path``; on a clean exit rename it onto ``path``.

    Args:
        path: the output file. Its folder must exist.
        mode: ``"w"`` (text, UTF-8) or ``"wb"``.
        what: how messages name the output.
        newline: as for :func:`open` (``""`` for the csv module).

    The temporary file is made with ``O_CREAT | O_EXCL`` (never an existing path or symlink),
    gets the permissions a new file would (``0o666`` minus the umask) and is removed if the
    block raises. ``os.replace`` then swaps it in: a symlink at ``path`` is replaced by the new
    file; the file the link pointed to is not touched.

    Raises:
        ValueError: ``path`` is a directory, or ``mode`` is not ``"w"`` / ``"wb"``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    target = check_output_path(path, what=what)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                               dir=target.parent if str(target.parent) else ".")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        if mode == "wb":
            fh: IO[Any] = os.fdopen(fd, "wb")
        else:
            fh = os.fdopen(fd, "w", encoding="utf-8", newline=newline)
        with fh:
            yield fh
            fh.flush()
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomic(
    path: str | os.PathLike[str], data: str | bytes, *, what: str | None = None
) -> Path:
    """Write ``data`` (``str``: UTF-8) to ``path`` whole or not at all (:func:`atomic_output`).

    Returns:
        ``path`` as a :class:`Path`.
    """
    with atomic_output(path, "wb" if isinstance(data, bytes) else "w", what=what) as fh:
        fh.write(data)
    return Path(path)


def refuse_symlinks(folder: str | os.PathLike[str], names: Any, *, what: str = "--out") -> None:
    """``ValueError`` if any of ``folder/NAME`` is a symlink (outputs that others' code writes).

    For files written by third-party code (stable-baselines3's model zips, TensorBoard logs)
    that cannot go through :func:`atomic_output`: a link planted there would be followed.
    """
    for name in names:
        p = Path(folder) / name
        if p.is_symlink():
            raise ValueError(f"{what}: {str(p)!r} is a symlink; refusing to write through it "
                             "(remove it first)")


__all__ = [
    "MAX_DEPTH",
    "MAX_TEXT_BYTES",
    "atomic_output",
    "check_depth",
    "check_output_path",
    "load_json",
    "load_yaml",
    "parse_json",
    "parse_yaml",
    "read_regular_bytes",
    "read_text",
    "refuse_symlinks",
    "write_atomic",
]
