"""A session bundle (``shared/RECORDING_FORMAT.md``): check it, read it, open archives.

* :func:`check_bundle` is the complete content validation the ingest API runs on an
  extracted upload: it returns **every** problem found, each as a
  :class:`~app.analysis.errors.Problem` (path in the bundle, specific message).
* :func:`load_session` runs the same checks and returns the typed
  :class:`~app.analysis.recording.Recording`, or raises
  :class:`~app.analysis.errors.InvalidRecording` with all the problems.
* :func:`open_bundle` accepts a bundle directory or a ``.zip``/``.tar``/``.tar.gz``
  archive (extracted safely into a temporary directory removed on exit).

The video check decodes the first frame only and takes the frame count from the MP4
sample table or from ffmpeg's stream copy (see :mod:`app.analysis.io.video`), so a
multi-GB video costs a read of the file at most, never a full decode.
"""
from __future__ import annotations

import json
import os
import shutil
import stat
import tarfile
import tempfile
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from app.analysis.errors import InvalidRecording, Problem
from app.analysis.io.accel import read_accel
from app.analysis.io.body import limb_joints, read_body, read_body_long
from app.analysis.io.calibration import (
    nominal_extrinsics_notes,
    pydantic_problems,
    read_calibration,
)
from app.analysis.io.depth import check_depth_files
from app.analysis.io.frames import frame_times_s, read_frames
from app.analysis.io.hashing import sha256_file
from app.analysis.io.limits import MAX_JSON_DEPTH, json_depth
from app.analysis.io.manifest import MAX_MANIFEST_FILES, Manifest, check_bundle_path
from app.analysis.io.video import probe_video
from app.analysis.recording import (
    NOT_TRACKED,
    AccelRecording,
    Calibration,
    ColorVideo,
    Recording,
    Skeleton,
)

__all__ = ["MANIFEST_NAME", "check_bundle", "load_session", "open_bundle", "extract_archive",
           "sha256_file"]

MANIFEST_NAME = "manifest.json"
_TOO_DEEP = object()  # json.loads gave up: nested beyond the interpreter's recursion limit
_CHUNK_BYTES = 1 << 20


@dataclass
class _Inspection:
    problems: list[Problem] = field(default_factory=list)
    manifest: Manifest | None = None
    video: ColorVideo | None = None
    calibration: Calibration | None = None
    skeleton: Skeleton | None = None
    accelerometer: AccelRecording | None = None
    depth_dir: Path | None = None
    notes: list[str] = field(default_factory=list)

    def add(self, path: str, message: str) -> None:
        self.problems.append(Problem(path, message))

    def run(self, reader, *args, **kwargs):
        """Call a reader; record its problems and return None when it fails."""
        try:
            return reader(*args, **kwargs)
        except InvalidRecording as exc:
            self.problems.extend(exc.problems)
            return None


# --------------------------------------------------------------------------- files
def _walk_files(root: Path, found: _Inspection) -> set[str]:
    """Every regular file under root as a bundle path; links and special files are problems."""
    files: set[str] = set()
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        base = Path(dirpath)
        for entry in list(dirnames) + filenames:
            full = base / entry
            rel = full.relative_to(root).as_posix()
            mode = full.lstat().st_mode
            if stat.S_ISLNK(mode):
                found.add(rel, "is a link; a bundle may hold only regular files and folders")
                if entry in dirnames:
                    dirnames.remove(entry)
            elif stat.S_ISDIR(mode):
                continue
            elif not stat.S_ISREG(mode):
                found.add(rel, "is not a regular file (device, socket or pipe)")
            else:
                files.add(rel)
    return files


def _check_files(root: Path, listed: dict[str, str], present: set[str], found: _Inspection,
                 *, report_unlisted: bool = True,
                 known_digests: Mapping[str, str] | None = None) -> None:
    for rel, digest in sorted(listed.items()):
        if rel == MANIFEST_NAME:
            found.add(MANIFEST_NAME, "files must not list manifest.json itself")
            continue
        if rel not in present:
            found.add(rel, "listed in manifest files but missing from the bundle")
            continue
        known = known_digests.get(rel) if known_digests else None
        actual = known if known is not None else sha256_file(root / rel)
        if actual != digest:
            found.add(rel, f"SHA-256 mismatch: manifest says {digest}, file has {actual}")
    for rel in sorted(present - set(listed) - {MANIFEST_NAME}) if report_unlisted else ():
        found.add(rel, "file in the bundle is not listed in manifest files (no SHA-256)")


def _raw_files(raw: object) -> dict[str, str]:
    """Safe, well-formed entries of ``files`` from a manifest that failed validation."""
    if not isinstance(raw, dict) or not isinstance(raw.get("files"), dict) \
            or len(raw["files"]) > MAX_MANIFEST_FILES:
        return {}
    out = {}
    for path, digest in raw["files"].items():
        try:
            check_bundle_path(path)
        except ValueError:
            continue
        if isinstance(digest, str):
            out[path] = digest
    return out


# --------------------------------------------------------------------------- content
def _check_content(root: Path, m: Manifest, present: set[str], found: _Inspection) -> None:
    for ref in m.referenced_files():
        if ref not in present:  # (a present but unlisted file is reported by _check_files)
            found.add(ref, "referenced by the manifest but missing from the bundle")
    if m.azure_kinect is not None:
        stamps = _check_azure_kinect(root, m, present, found)
    else:
        stamps = _check_kinect_v2(root, m, present, found)
    if found.skeleton is not None and stamps is not None:
        _check_limb(found.skeleton, m, stamps, found)

    if m.accelerometer is not None and m.accelerometer.file in present:
        a = m.accelerometer
        found.accelerometer = found.run(read_accel, root / a.file, a.format, channel=a.channel,
                                        units=a.units, time_unit=a.time_unit,
                                        gyroscope_channel=a.gyroscope_channel,
                                        gyroscope_units=a.gyroscope_units, name=a.file)
        if found.accelerometer is not None:
            found.notes += found.accelerometer.notes


def _check_azure_kinect(root: Path, m: Manifest, present: set[str], found: _Inspection
                        ) -> np.ndarray | None:
    """The MKV (video, calibration) and the body JSON of an Azure Kinect capture; the
    color frames' device times (µs)."""
    from app.analysis.io.k4a_capture import read_azure_capture  # PyAV only when needed

    part = m.azure_kinect
    assert part is not None
    if part.recording not in present:
        return None
    capture = found.run(read_azure_capture, root, part, read_body=part.body in present)
    if capture is None:
        return None
    found.video, found.calibration = capture.video, capture.calibration.calibration
    found.skeleton = capture.skeleton
    return capture.video.timestamps_us


def _check_kinect_v2(root: Path, m: Manifest, present: set[str], found: _Inspection
                     ) -> np.ndarray | None:
    """frames.csv, the video, calibration.json, body.csv and the depth folder; the color
    frames' times (µs, from frames.csv)."""
    k = m.kinect
    assert k is not None
    stamps = (found.run(read_frames, root / k.frames, name=k.frames)
              if k.frames in present else None)
    if stamps is not None and k.video in present:
        probe = found.run(probe_video, root / k.video, name=k.video)
        if probe is not None:
            if probe.n_frames != stamps.size:
                found.add(k.video, f"video has {probe.n_frames} frames but {k.frames} has "
                                   f"{stamps.size} rows (one row per color frame is required)")
            else:
                found.video = ColorVideo(path=root / k.video, frame_times_s=frame_times_s(stamps),
                                         timestamps_us=stamps, width=probe.width,
                                         height=probe.height, codec=probe.codec)

    calib = (found.run(read_calibration, root / k.calibration, name=k.calibration)
             if k.calibration in present else None)
    found.calibration = calib
    if calib is not None and found.video is not None:
        c = calib.color
        if (c.width, c.height) != (found.video.width, found.video.height):
            found.add(k.calibration, f"color size {c.width}x{c.height} differs from the video's "
                                     f"{found.video.width}x{found.video.height}")

    if k.body in present and stamps is not None:
        t0_us = float(stamps[0])
        if k.body_format == "long":
            found.skeleton = found.run(read_body_long, root / k.body, t0_us=t0_us,
                                       body_id=k.body_id, name=k.body)
        elif calib is not None:  # the wide layout needs the calibration (else reported)
            found.skeleton = found.run(read_body, root / k.body, k.body_format, t0_us=t0_us,
                                       calibration=calib, body_id=k.body_id, name=k.body)
            found.notes += nominal_extrinsics_notes(calib, k.calibration)

    if k.depth is not None:
        _check_depth(root, m, k.depth, calib, stamps, found)
    return stamps


def _check_depth(root: Path, m: Manifest, folder: str, calib: Calibration | None,
                 stamps: np.ndarray | None, found: _Inspection) -> None:
    """The depth folder and the depth frames the manifest lists in it."""
    depth = root / folder
    if not depth.is_dir() or depth.is_symlink():
        found.add(folder, "kinect.depth names a folder that is not in the bundle")
        return
    found.depth_dir = depth
    if calib is not None:
        found.problems.extend(check_depth_files(root, folder, list(m.files), calib.depth,
                                                None if stamps is None else int(stamps.size)))


def _check_limb(skeleton: Skeleton, m: Manifest, stamps: np.ndarray, found: _Inspection) -> None:
    side = m.side
    missing = [j for j in limb_joints(side) if j not in skeleton.joints]
    if missing:
        found.add(m.body_file, f"body {skeleton.body_id} lacks the {m.limb} joint(s) "
                                 f"{', '.join(missing)} (needed: {', '.join(limb_joints(side))})")
        return
    video_end_s = (stamps[-1] - stamps[0]) / 1e6
    for joint in limb_joints(side)[1:]:
        track = skeleton.joints[joint]
        seen = track.times_s[track.state != NOT_TRACKED]
        if seen.size == 0:
            found.add(m.body_file, f"{joint} of body {skeleton.body_id} is never tracked")
        elif seen[-1] < 0.0 or seen[0] > video_end_s:
            found.add(m.body_file, f"{joint} is tracked from {seen[0]:.2f} s to "
                                   f"{seen[-1]:.2f} s, outside the color video (0 to "
                                   f"{video_end_s:.2f} s from the first color frame): "
                                   "skeleton and video do not overlap")


def _inspect(root: Path, expected_station_id: str | None, verify_hashes: bool,
             known_digests: Mapping[str, str] | None = None) -> _Inspection:
    root = Path(root)
    found = _Inspection()
    if not root.is_dir():
        found.add("", f"bundle root {root} is not a directory")
        return found
    present = _walk_files(root, found)
    manifest_path = root / MANIFEST_NAME
    if MANIFEST_NAME not in present:
        found.add(MANIFEST_NAME, "missing: the bundle root must hold manifest.json")
        return found
    try:
        raw = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        found.add(MANIFEST_NAME, f"not valid JSON: {exc}")
        return found
    except RecursionError:
        raw = _TOO_DEEP
    if raw is _TOO_DEEP or json_depth(raw) > MAX_JSON_DEPTH:
        found.add(MANIFEST_NAME, f"nested more than {MAX_JSON_DEPTH} levels deep")
        return found
    try:
        manifest = Manifest.model_validate(raw)
    except ValidationError as exc:
        found.problems.extend(pydantic_problems(exc, MANIFEST_NAME))
        if verify_hashes:
            _check_files(root, _raw_files(raw), present, found, report_unlisted=False,
                         known_digests=known_digests)
        station = raw.get("station_id") if isinstance(raw, dict) else None
        if expected_station_id is not None and isinstance(station, str) \
                and station != expected_station_id:
            found.add(MANIFEST_NAME, _station_msg(station, expected_station_id))
        return found
    found.manifest = manifest
    if expected_station_id is not None and manifest.station_id != expected_station_id:
        found.add(MANIFEST_NAME, _station_msg(manifest.station_id, expected_station_id))
    if verify_hashes:
        _check_files(root, manifest.files, present, found, known_digests=known_digests)
    _check_content(root, manifest, present, found)
    return found


def _station_msg(got: str, expected: str) -> str:
    return (f"station_id: {got!r} is not the uploading station {expected!r} (a station may only "
            "upload its own recordings)")


def check_bundle(root: Path, *, expected_station_id: str | None = None,
                 verify_hashes: bool = True,
                 known_digests: Mapping[str, str] | None = None) -> list[Problem]:
    """Validate an extracted bundle directory completely; return every problem found.

    Checks: manifest.json against :class:`Manifest` (one problem per field error, the
    message led by the field path); every ``files`` entry present with a matching
    SHA-256 (streamed); no unlisted file, link or special file; every referenced file
    present; frames.csv, body.csv, calibration.json and the accelerometer file through
    their readers (headers, columns, units, NaNs, monotonic time, rate >= 50 Hz, IDE
    channel present); the video opens, decodes and has one frame per frames.csv row;
    the limb's shoulder, elbow and wrist are in the chosen body, and its elbow and wrist
    are tracked within the video's span; ``station_id`` equals ``expected_station_id``
    when given. An empty list means the bundle is valid.

    ``known_digests`` maps bundle paths to the lowercase hex SHA-256 of the file's
    bytes that the caller already computed from exactly the bytes it wrote (the ingest
    hashes each member while extracting it), so that a multi-GB file is not read and
    hashed a second time. A listed file is compared using its known digest instead of
    being re-read; every other check is unchanged, and files not in the mapping are
    hashed as usual. The caller vouches for these digests.
    """
    return _inspect(Path(root), expected_station_id, verify_hashes, known_digests).problems


def load_session(root: Path, *, verify_hashes: bool = True) -> Recording:
    """Read a bundle directory into a :class:`Recording` after :func:`check_bundle`.

    Raises :class:`InvalidRecording` listing every problem when the bundle is not valid.
    """
    root = Path(root)
    found = _inspect(root, None, verify_hashes)
    if found.problems:
        raise InvalidRecording(found.problems)
    assert found.manifest and found.video and found.calibration and found.skeleton
    return Recording(root=root, manifest=found.manifest, video=found.video,
                            calibration=found.calibration, skeleton=found.skeleton,
                            accelerometer=found.accelerometer, depth_dir=found.depth_dir,
                            notes=found.notes)


# --------------------------------------------------------------------------- archives
def _safe_member(name: str) -> str | None:
    """The member's bundle path, or None for the archive root itself; raises ValueError."""
    clean = name.rstrip("/")
    if clean in ("", "."):
        return None
    if clean.startswith("./"):
        clean = clean[2:]
    check_bundle_path(clean)
    if any(part in ("", ".") for part in clean.split("/")):
        raise ValueError(f"path {name!r} has empty or '.' components")
    return clean


def extract_archive(archive: Path, dest: Path) -> None:
    """Extract a ``.zip``/``.tar``/``.tar.gz`` bundle archive into ``dest`` safely.

    Rejects (before writing anything) absolute paths, ``..``, links, devices and other
    special entries, and duplicate names; raises :class:`InvalidRecording` listing
    every unsafe entry. Files are copied in 1 MiB chunks.
    """
    archive = Path(archive)
    label = archive.name
    if zipfile.is_zipfile(archive):
        _extract_zip(archive, dest, label)
    elif _is_tar(archive):
        _extract_tar(archive, dest, label)
    else:
        raise InvalidRecording(Problem(label, _not_an_archive(archive)))


#: A zip's local file header and empty-archive end record; a gzip stream's magic.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_GZIP_MAGIC = b"\x1f\x8b"


def _not_an_archive(path: Path) -> str:
    """Why a file is not an archive we can open: a zip or gzip that stops short (a copy
    not finished, a download cut) says so, rather than "not an archive"."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        return f"cannot be read: {exc.strerror or exc}"
    if head.startswith(_ZIP_MAGIC):
        return ("a zip archive that is cut short or damaged (its directory at the end is "
                "missing): was it copied completely?")
    if head.startswith(_GZIP_MAGIC):
        return ("a gzip file that is not a complete tar.gz archive (cut short or damaged): "
                "was it copied completely?")
    return "not a zip, tar or tar.gz archive"


def _is_tar(path: Path) -> bool:
    try:
        return tarfile.is_tarfile(path)
    except OSError:
        return False


def _plan(entries: list[tuple[str, str]], label: str) -> list[tuple[str, str]]:
    """Validate (name, kind) entries; return (bundle path, kind) or raise with every problem."""
    problems: list[Problem] = []
    out, seen = [], set()
    for name, kind in entries:
        try:
            rel = _safe_member(name)
        except ValueError as exc:
            problems.append(Problem(name, f"unsafe archive entry: {exc}"))
            continue
        if kind not in ("file", "dir"):
            problems.append(Problem(name, f"unsafe archive entry: a {kind} (only regular files "
                                          "and folders are allowed)"))
            continue
        if rel is None:
            continue
        if rel in seen:
            problems.append(Problem(rel, "archive holds this entry twice"))
            continue
        seen.add(rel)
        out.append((rel, kind))
    if problems:
        raise InvalidRecording(problems)
    return out


def _extract_zip(archive: Path, dest: Path, label: str) -> None:
    try:
        with zipfile.ZipFile(archive) as zf:
            infos = zf.infolist()
            kinds = []
            for info in infos:
                mode = info.external_attr >> 16
                if stat.S_ISLNK(mode):
                    kinds.append("link")
                elif mode and not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
                    kinds.append("special file")
                else:
                    kinds.append("dir" if info.is_dir() else "file")
            plan = _plan([(i.filename, k) for i, k in zip(infos, kinds, strict=True)], label)
            by_name = {_safe_member(i.filename): i for i in infos}
            _write_plan(plan, dest, lambda rel: zf.open(by_name[rel]))
    except (zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise InvalidRecording(Problem(label, f"damaged zip archive: {exc}")) from None


def _write_plan(plan, dest: Path, open_member) -> None:
    """Create the planned ``(path, kind)`` entries under ``dest``: folders, and files
    copied in bounded chunks from ``open_member(path)`` (a readable binary stream)."""
    for rel, kind in plan:
        target = dest / rel
        if kind == "dir":
            target.mkdir(parents=True, exist_ok=True)
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        src = open_member(rel)
        assert src is not None
        with src, open(target, "wb") as dst:
            shutil.copyfileobj(src, dst, _CHUNK_BYTES)


def _extract_tar(archive: Path, dest: Path, label: str) -> None:
    def kind(member: tarfile.TarInfo) -> str:
        if member.isreg():
            return "file"
        if member.isdir():
            return "dir"
        if member.issym() or member.islnk():
            return "link"
        if member.isfifo():
            return "special file"
        if member.isdev():
            return "device"
        return "special file"

    try:
        with tarfile.open(archive, "r:*") as tf:
            members = tf.getmembers()
            plan = _plan([(m.name, kind(m)) for m in members], label)
            by_name = {_safe_member(m.name): m for m in members}
            _write_plan(plan, dest, lambda rel: tf.extractfile(by_name[rel]))
    except (tarfile.TarError, EOFError) as exc:
        raise InvalidRecording(Problem(label, f"damaged tar archive: {exc}")) from None


@contextmanager
def open_bundle(path: Path | str, *, verify_hashes: bool = True) -> Iterator[Recording]:
    """Open a bundle directory or archive as a :class:`Recording`.

    An archive is extracted into a private temporary directory, removed on exit (the
    recording's paths are valid only inside the ``with`` block). Raises
    :class:`InvalidRecording` for an unsafe archive or invalid content.
    """
    path = Path(path)
    if path.is_dir():
        yield load_session(path, verify_hashes=verify_hashes)
        return
    if not path.is_file():
        raise InvalidRecording(Problem(str(path), "no such bundle directory or archive"))
    tmp = Path(tempfile.mkdtemp(prefix="tremor-bundle-"))
    try:
        extract_archive(path, tmp)
        yield load_session(tmp, verify_hashes=verify_hashes)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
