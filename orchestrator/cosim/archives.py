"""Zip archives headneck opens (``.fmu``, ``.ssp``): entry names checked, then extracted.

An entry with an absolute path or a ``..`` component, or a name used twice, is
refused before anything is extracted (``zipfile`` would silently rewrite it, or
let the last one win, so the archive would not be what it says); so is an
entry larger than :data:`MAX_ENTRY` bytes or compressed more than
:data:`MAX_RATIO` times (a zip bomb fills the disk).  A damaged member (bad
CRC, broken deflate stream, truncated file) becomes an :class:`ArchiveError`
naming the archive and the member.

An ``.ssp`` archive is code (its FMUs run in this Python), so
:func:`open_archive` extracts only what the system uses: the SSD, the FMUs and
``.ssv`` files it names, the scenario file and the tables it names; each of
those paths must resolve inside the extraction folder, or the archive is
refused before anything runs.
"""
from pathlib import Path, PurePosixPath
import os
import shutil
import tempfile
import zipfile
import zlib

from orchestrator.errors import HeadneckError

# what zipfile raises on a damaged or unusual archive, besides OSError
_DAMAGE = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError,
           ValueError, UnicodeDecodeError)


# bounds on what one archive may unpack to: headneck's FMUs are < 1 MB, its tables
# < 10 MB; deflate of ordinary files rarely exceeds 20:1, a zip bomb reaches 1000:1
MAX_ENTRY = 256 * 2**20          # bytes, one entry
MAX_TOTAL = 1024 * 2**20         # bytes, everything extracted from one archive
MAX_RATIO = 200                  # uncompressed / compressed size, entries above 1 MiB


class ArchiveError(HeadneckError):
    """A zip archive that cannot be used as it is; the message names the entry."""


def unsafe_entry(name):
    """Why the entry ``name`` may not be extracted, or None if it may."""
    posix = name.replace("\\", "/")
    if posix.startswith("/") or (len(posix) > 1 and posix[1] == ":"):
        return "an absolute path"
    if ".." in PurePosixPath(posix).parts:
        return "a '..' component"
    return None


def check_entries(z, path):
    """Raise ArchiveError for the first entry of the open ZipFile ``z`` that would not
    land inside the extraction folder, or whose name another entry also uses."""
    seen = set()
    for name in z.namelist():
        why = unsafe_entry(name)
        if why is not None:
            raise ArchiveError(f"{path}: entry {name!r} has {why}; refused (nothing extracted)")
        key = name.replace("\\", "/").rstrip("/")
        if key in seen:
            raise ArchiveError(f"{path}: entry {name!r} appears twice (which one is meant?); "
                               "refused (nothing extracted)")
        seen.add(key)


def check_sizes(path, infos):
    """Raise ArchiveError if the members ``infos`` would unpack beyond the bounds above."""
    total = 0
    for info in infos:
        size, packed = info.file_size, max(info.compress_size, 1)
        if size > MAX_ENTRY:
            raise ArchiveError(f"{path}: entry {info.filename!r} unpacks to {size} bytes; "
                               f"expected at most {MAX_ENTRY} (refused, nothing extracted)")
        if size > 2**20 and size / packed > MAX_RATIO:
            raise ArchiveError(f"{path}: entry {info.filename!r} is compressed {size / packed:.0f}"
                               f" times ({packed} -> {size} bytes); expected at most {MAX_RATIO} "
                               "(a zip bomb?); refused, nothing extracted")
        total += size
    if total > MAX_TOTAL:
        raise ArchiveError(f"{path}: unpacks to {total} bytes; expected at most {MAX_TOTAL} "
                           "(refused, nothing extracted)")


def verify(path):
    """Check the zip archive ``path`` without extracting it: every entry name, and every
    member's data against its CRC.  Raises ArchiveError naming the entry or member."""
    path = Path(path)
    member = None
    try:
        with zipfile.ZipFile(path) as z:
            check_entries(z, path)
            check_sizes(path, z.infolist())
            for member in z.infolist():
                with z.open(member) as f:
                    while f.read(1 << 20):
                        pass
    except ArchiveError:
        raise
    except OSError as err:
        raise ArchiveError(f"{path}: cannot read ({err.strerror or err})") from None
    except _DAMAGE as err:
        if member is None:
            raise ArchiveError(f"{path}: not a zip archive ({err})") from None
        raise ArchiveError(f"{path}: member {member.filename!r} is damaged ({err})") from None


def extract(path, folder, names=None):
    """Check every entry of the zip archive ``path``, then extract it (``names``: only
    those entries) into ``folder``.

    Raises ArchiveError (no such file, not a zip archive, unsafe entry, damaged
    member); what was extracted before a damaged member stays for the caller to remove.
    """
    path = Path(path)
    if not path.is_file():
        raise ArchiveError(f"{path}: no such file")
    member = None
    try:
        with zipfile.ZipFile(path) as z:
            check_entries(z, path)
            members = [z.getinfo(n) for n in names] if names is not None else z.infolist()
            check_sizes(path, members)
            for member in members:
                z.extract(member, folder)
    except KeyError as err:
        raise ArchiveError(f"{path}: {err.args[0]}") from None
    except ArchiveError:
        raise
    except OSError as err:
        where = f" (member {member.filename!r})" if member is not None else ""
        raise ArchiveError(f"{path}: cannot extract{where}: {err.strerror or err}") from None
    except _DAMAGE as err:
        if member is None:
            raise ArchiveError(f"{path}: not a zip archive ({err})") from None
        raise ArchiveError(f"{path}: member {member.filename!r} is damaged ({err})") from None
    return Path(folder)


def _inside(folder, relative_to, name, what, path):
    """The archive entry name of ``name`` (a path relative to the folder ``relative_to``
    inside the extraction ``folder``); ArchiveError if it resolves outside."""
    target = Path(os.path.normpath(Path(relative_to) / name))
    try:
        entry = target.relative_to(folder)
    except ValueError:
        raise ArchiveError(f"{path}: {what} {_short(name)} points outside the archive; expected "
                           "a path inside it (refused before anything runs)") from None
    return entry.as_posix()


def _short(value, limit=80):
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}... ({len(text)} characters)"


def _scenario_tables(toml_file):
    """(what, relative path) of every file the scenario file ``toml_file`` names: csv
    stimuli, variants' parameter files, metrics' reference tables."""
    from orchestrator.tomlreader import tomllib
    try:
        with open(toml_file, "rb") as fh:
            d = tomllib.load(fh)
    except Exception:            # the scenario loader names what is wrong with it
        return []
    found = []

    def stimuli(table, owner):
        for target, spec in (table or {}).items() if isinstance(table, dict) else ():
            csv = spec.get("csv") if isinstance(spec, dict) else None
            if isinstance(csv, dict) and isinstance(csv.get("file"), str):
                found.append((f"{owner} {target} csv file", csv["file"]))

    stimuli(d.get("stimuli"), "stimulus")
    for v in d.get("variants", []) if isinstance(d.get("variants"), list) else ():
        if isinstance(v, dict):
            stimuli(v.get("stimuli"), f"variant {v.get('label')!r} stimulus")
            if isinstance(v.get("parameter_file"), str):
                found.append((f"variant {v.get('label')!r} parameter_file", v["parameter_file"]))
            if isinstance(v.get("options"), dict) and isinstance(v["options"].get("reference"), str):
                found.append((f"variant {v.get('label')!r} reference table",
                              v["options"]["reference"]))
    for i, m in enumerate(d.get("metrics", []) if isinstance(d.get("metrics"), list) else (), 1):
        options = m.get("options") if isinstance(m, dict) else None
        if isinstance(options, dict) and isinstance(options.get("reference"), str):
            found.append((f"[[metrics]] #{i} reference table", options["reference"]))
    return found


def open_archive(path):
    """Extract what an exported ``.ssp`` archive's system uses into a new temporary folder.

    Returns ``(folder, ssd, toml)``: the folder (delete it when done), its
    ``SystemStructure.ssd`` and its ``resources/scenario.toml`` (None if the
    archive has none).  Every FMU and ``.ssv`` source the SSD names and every table
    the scenario names must resolve inside the folder (ArchiveError otherwise, before
    any FMU is loaded); entries nothing names are not extracted.  On any error the
    folder is deleted here.
    """
    from orchestrator.cosim.ssp import ssd_sources
    folder = Path(tempfile.mkdtemp(prefix="headneck_ssp_")).resolve()
    try:
        path = Path(path)
        if not path.is_file():
            raise ArchiveError(f"{path}: no such file")
        try:
            with zipfile.ZipFile(path) as z:
                check_entries(z, path)          # unsafe or twice-used names first
                names = set(z.namelist())
        except ArchiveError:
            raise
        except (OSError, *_DAMAGE) as err:
            raise ArchiveError(f"{path}: not a zip archive ({err})") from None
        if "SystemStructure.ssd" not in names:
            raise ArchiveError(f"{path}: no SystemStructure.ssd at the top of the archive")
        first = ["SystemStructure.ssd"] + (["resources/scenario.toml"]
                                           if "resources/scenario.toml" in names else [])
        extract(path, folder, first)
        ssd = folder / "SystemStructure.ssd"
        toml = folder / "resources" / "scenario.toml"
        wanted = []
        for what, source in ssd_sources(ssd):
            entry = _inside(folder, folder, source, f"SystemStructure.ssd: {what}", path)
            if entry not in names:
                raise ArchiveError(f"{path}: SystemStructure.ssd: {what} {_short(source)} is "
                                   "not in the archive")
            wanted.append(entry)
        if toml.exists():
            for what, table in _scenario_tables(toml):
                entry = _inside(folder, toml.parent, table, f"resources/scenario.toml: {what}",
                                path)
                if entry in names:           # a missing one: the scenario loader names it
                    wanted.append(entry)
        extract(path, folder, sorted(set(wanted) - set(first)))
        return folder, ssd, toml if toml.exists() else None
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
