"""The versioned on-disk dataset format: the one module that reads and writes it.

A dataset is a directory ``DIR``::

    DIR/info.json                          index: format, version, generator, rate, sensor,
                                           feature table, episode entries, world seeds per split
    DIR/episodes/episode_000000.h5         one HDF5 file per episode (datasets listed in FEATURES)
    DIR/episodes/episode_000001.h5
    ...

The feature table :data:`FEATURES` (dataset path, dtype, symbolic shape, unit, description) is
defined once, here, and drives the writer, the reader, the ``features`` block of ``info.json``
and the validator.  Symbolic dimensions: ``T`` frames, ``T+1`` ragged offsets, ``U`` units,
``C`` contacts in the episode, ``n`` centre-line samples, ``V``/``F`` mesh vertices/faces;
integers are fixed sizes.  ``docs/dataset.md`` documents the format for tools outside this package
(plain ``h5py`` suffices to read it).

Writes are atomic: an episode file (or ``info.json``) is written under a temporary name in the same
directory and moved into place with ``os.replace``, so a killed generator leaves either the old
file or the new one, never half of one.  A generator resumes with :func:`load_info`.

Splits are by *world*: :func:`split_of` hashes the world seed, so every episode of a world lands in
the same split and no world leaks from training into validation or test.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
from pathlib import Path
from typing import Iterable

import numpy as np

from . import t6

log = logging.getLogger(__name__)

FORMAT = "tensegrity-crawl"
FORMAT_VERSION = 3
#: Older versions still read, and the features they may not give: version 2's ``imu/*`` came
#: from MuJoCo's accelerometer, which does not integrate to the motion (docs/dataset.md, "Versioning").
STALE_FEATURES: dict[int, tuple[str, ...]] = {2: ("imu/",)}
INFO_FILE = "info.json"
EPISODE_DIR = "episodes"
SPLITS = ("train", "val", "test")
ATTR_KEYS = ("world", "gait", "robot", "episode", "format_version")
"""HDF5 file attributes, each a JSON string."""
_COMPRESS_MIN = 4096  # compress datasets with at least this many elements (gzip 4 + shuffle)
_NORMAL_TOL = 1e-3
_ROTATION_TOL = 1e-3


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, or does not follow the format (one-line message naming the file)."""


@dataclasses.dataclass(frozen=True)
class Feature:
    """One dataset of an episode file.

    Attributes
    ----------
    name : str
        HDF5 dataset path, e.g. ``"thread/reading"``.
    dtype : str
        Stored numpy dtype name.
    dims : tuple
        Symbolic shape: ``"T"``, ``"T+1"``, ``"U"``, ``"C"``, ``"n"``, ``"V"``, ``"F"`` or an int.
    unit : str
        SI unit (``"1"`` for dimensionless).
    description : str
        What it holds.
    """

    name: str
    dtype: str
    dims: tuple
    unit: str
    description: str

    @property
    def per_frame(self) -> bool:
        """Whether the first axis is time (one row per frame)."""
        return self.dims[0] == "T"

    def shape(self, n_units: int) -> list[int]:
        """Shape for ``info.json``: variable dimensions as -1, ``U`` resolved to ``n_units``."""
        return [n_units if d == "U" else (d if isinstance(d, int) else -1) for d in self.dims]

    def to_info(self, n_units: int) -> dict:
        """The ``info.json`` entry of this feature."""
        return {"dtype": self.dtype, "shape": self.shape(n_units), "dims": [str(d) for d in self.dims],
                "unit": self.unit, "description": self.description}


_NN, _NT = t6.N_NODES, t6.N_THREADS
FEATURES: dict[str, Feature] = {f.name: f for f in (
    Feature("time", "float64", ("T",), "s", "simulated time of each frame"),
    Feature("thread/reading", "float32", ("T", "U", _NT), "m",
            "thread sensor readings, calibrated to length (simdata.sensors), thread order of simdata.t6.THREADS"),
    Feature("thread/length", "float32", ("T", "U", _NT), "m", "true thread lengths"),
    Feature("valves", "float32", ("T", "U", 2), "1",
            "valve commands 0..1; column 0 = Pattern 1 (grip), column 1 = Pattern 2 (extend)"),
    Feature("pressure", "float32", ("T", "U", 2), "Pa", "muscle gauge pressure, columns as valves"),
    Feature("nodes/world", "float32", ("T", "U", _NN, 3), "m", "node positions in the world, node order of simdata.t6"),
    Feature("nodes/unit", "float32", ("T", "U", _NN, 3), "m", "node positions in the unit frame (simdata.frames)"),
    Feature("pose/rotation", "float32", ("T", "U", 3, 3), "1", "rotation unit frame -> world (simdata.frames.unit_pose)"),
    Feature("pose/translation", "float32", ("T", "U", 3), "m", "unit frame origin (node centroid) in the world"),
    Feature("contacts/start", "int64", ("T+1",), "1",
            "ragged offsets: the contacts of frame k are rows start[k]:start[k+1] of contacts/*"),
    Feature("contacts/pos", "float32", ("C", 3), "m", "contact point in the world"),
    Feature("contacts/normal", "float32", ("C", 3), "1", "unit contact normal, pointing from the wall into the robot"),
    Feature("contacts/force", "float32", ("C",), "N", "normal contact force"),
    Feature("contacts/unit", "int16", ("C",), "1", "unit index of the robot body in contact"),
    Feature("contacts/node", "int16", ("C",), "1", "node index in contact, -1 = on a strut's rod"),
    Feature("imu/gyro", "float32", ("T", "U", 3), "rad/s",
            "IMU gyro readings (simdata.sensors.ImuModel), sensor frame of the unit's IMU strut (simdata.robot._add_imus)"),
    Feature("imu/accel", "float32", ("T", "U", 3), "m/s^2",
            "IMU accelerometer readings: specific force (acceleration minus gravity), sensor frame"),
    Feature("imu/gyro_true", "float32", ("T", "U", 3), "rad/s",
            "true angular velocity of the IMU strut, frame mean (its rotation over the frame / frame length; "
            "simdata.robot.Robot.imu)"),
    Feature("imu/accel_true", "float32", ("T", "U", 3), "m/s^2",
            "true specific force at the IMU site, frame mean (velocity change over the frame / frame length, "
            "minus gravity)"),
    Feature("contact_truth/unit_force", "float32", ("T", "U"), "N",
            "summed wall normal force on the unit (floor excluded; simdata.sim.Simulation.contact_truth)"),
    Feature("contact_truth/bilateral", "uint8", ("T", "U"), "1",
            "1 where the walls press the unit from opposite sides (two contacts > 0.05 N, normals > 120 deg apart)"),
    Feature("contact_truth/pad_slip", "float32", ("T", "U"), "m/s",
            "tangential slip speed of the unit's wall contacts, weighted by normal force (0 without contact)"),
    Feature("contact_truth/penetration", "float32", ("T", "U"), "m", "deepest wall penetration of the unit (0 if none)"),
    Feature("world/centerline", "float64", ("n", 3), "m", "world centre line samples"),
    Feature("world/arclength", "float64", ("n",), "m", "arc length of each centre-line sample"),
    Feature("world/radius", "float64", ("n",), "m", "nominal passage radius at each centre-line sample"),
    Feature("world/mesh_vertices", "float32", ("V", 3), "m", "truth wall mesh vertices (copy)"),
    Feature("world/mesh_faces", "int32", ("F", 3), "1", "truth wall mesh triangles (vertex indices)"),
)}
"""The feature table: every dataset of an episode file, defined once."""


# --------------------------------------------------------------------------- helpers


def _json_default(obj):
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _dumps(obj, where: str, **kw) -> str:
    try:
        return json.dumps(obj, default=_json_default, allow_nan=False, **kw)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"{where}: not valid JSON ({exc})") from None


from .io import sha256 as _sha256  # noqa: E402  (the one file checksum)
from .io import write_text_atomic  # noqa: E402


def _fsync(path: Path) -> None:
    with open(path, "rb") as fh:
        os.fsync(fh.fileno())


def episode_file(index: int) -> str:
    """Path of episode ``index`` relative to the dataset root, ``episodes/episode_{index:06d}.h5``."""
    return f"{EPISODE_DIR}/episode_{int(index):06d}.h5"


def split_of(world_seed: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> str:
    """Deterministic split of a world: ``"train"``, ``"val"`` or ``"test"``.

    Hashes the world seed (sha256, independent of Python's hash randomisation and of numpy), maps
    it to a uniform number u in [0, 1) and cuts it at the cumulative ``fractions``.  All episodes
    of one world therefore share a split, so no world leaks across splits.

    Parameters
    ----------
    world_seed : int
        Seed of the world generator.
    fractions : (3,) float
        Train, val and test fractions, non-negative, summing to 1.
    """
    if isinstance(world_seed, bool) or not isinstance(world_seed, (int, np.integer)):
        raise ValueError(f"world_seed must be an integer, got {world_seed!r}")
    fr = tuple(float(f) for f in fractions)
    if len(fr) != 3 or any(not math.isfinite(f) or f < 0 for f in fr) or abs(sum(fr) - 1.0) > 1e-9:
        raise ValueError(f"fractions must be three non-negative numbers summing to 1, got {fractions!r}")
    digest = hashlib.sha256(f"{FORMAT}/split/{int(world_seed)}".encode()).digest()
    u = int.from_bytes(digest[:8], "big") / 2.0**64
    if u < fr[0]:
        return "train"
    if u < fr[0] + fr[1]:
        return "val"
    return "test"


# --------------------------------------------------------------------------- validation


def _check_array(feature: Feature, value, where: str) -> np.ndarray:
    """Cast one array to its feature dtype, refusing kind changes, overflow and non-finite values."""
    target = np.dtype(feature.dtype)
    try:
        a = np.asarray(value)
    except Exception as exc:  # ragged lists and the like
        raise DatasetError(f"{where}: {feature.name} is not an array ({exc})") from None
    if a.ndim != len(feature.dims):
        raise DatasetError(f"{where}: {feature.name} has shape {a.shape}, expected {len(feature.dims)} dimensions "
                           f"({', '.join(map(str, feature.dims))})")
    if target.kind == "f":
        if a.dtype.kind not in "fiu":
            raise DatasetError(f"{where}: {feature.name} has dtype {a.dtype}, expected {feature.dtype}")
        with np.errstate(over="ignore", invalid="ignore"):
            out = a.astype(target)
        bad = int(np.count_nonzero(~np.isfinite(out)))
        if bad:
            raise DatasetError(f"{where}: {feature.name} contains {bad} NaN/inf value(s)")
    else:
        if a.dtype.kind not in "iu":
            raise DatasetError(f"{where}: {feature.name} has dtype {a.dtype}, expected integer {feature.dtype}")
        info = np.iinfo(target)
        if a.size and (a.min() < info.min or a.max() > info.max):
            raise DatasetError(f"{where}: {feature.name} values [{a.min()}, {a.max()}] do not fit {feature.dtype}")
        out = a.astype(target)
    return out


def _resolve_dims(arrays: dict[str, np.ndarray], where: str, n_units: int | None) -> dict[str, int]:
    """Check that the symbolic dimensions agree across features; return their sizes."""
    sizes: dict[str, int] = {}
    if n_units is not None:
        sizes["U"] = int(n_units)
    for name, f in FEATURES.items():
        shape = arrays[name].shape
        for axis, (d, s) in enumerate(zip(f.dims, shape)):
            key, size = (("T", s - 1) if d == "T+1" else (d, s))
            if isinstance(d, int):
                if s != d:
                    raise DatasetError(f"{where}: {name} has shape {shape}, axis {axis} should be {d}")
                continue
            if key in sizes and sizes[key] != size:
                raise DatasetError(f"{where}: {name} has shape {shape}, axis {axis} ({d}) disagrees with "
                                   f"{key} = {sizes[key]} set by the other features")
            sizes[key] = size
    if sizes.get("T", 0) < 1:
        raise DatasetError(f"{where}: an episode needs at least one frame")
    if sizes.get("U", 0) < 1:
        raise DatasetError(f"{where}: an episode needs at least one unit")
    return sizes


def _check_semantics(a: dict[str, np.ndarray], sizes: dict[str, int], where: str) -> None:
    """Content checks beyond shape and dtype (offsets, indices, ranges)."""
    t = a["time"]
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise DatasetError(f"{where}: time is not strictly increasing")
    start, C = a["contacts/start"], sizes.get("C", 0)
    if start[0] != 0 or start[-1] != C or np.any(np.diff(start) < 0):
        raise DatasetError(f"{where}: contacts/start must rise from 0 to the contact count {C} "
                           f"(got {start[0]} .. {start[-1]}, monotone: {bool(np.all(np.diff(start) >= 0))})")
    u, n = a["contacts/unit"], a["contacts/node"]
    if C and (u.min() < 0 or u.max() >= sizes["U"]):
        raise DatasetError(f"{where}: contacts/unit outside 0..{sizes['U'] - 1}")
    if C and (n.min() < -1 or n.max() >= _NN):
        raise DatasetError(f"{where}: contacts/node outside -1..{_NN - 1}")
    if C:
        norm = np.linalg.norm(a["contacts/normal"].astype(np.float64), axis=-1)
        if np.max(np.abs(norm - 1.0)) > _NORMAL_TOL:
            raise DatasetError(f"{where}: contacts/normal are not unit vectors (|n| - 1 up to {np.max(np.abs(norm - 1.0)):.3g})")
        if np.any(a["contacts/force"] < 0):
            raise DatasetError(f"{where}: contacts/force has negative normal forces")
    for name in ("contact_truth/unit_force", "contact_truth/pad_slip", "contact_truth/penetration"):
        if a[name].size and a[name].min() < 0:
            raise DatasetError(f"{where}: {name} has negative values")
    if a["contact_truth/bilateral"].size and a["contact_truth/bilateral"].max() > 1:
        raise DatasetError(f"{where}: contact_truth/bilateral must be 0 or 1")
    v = a["valves"]
    if v.size and (v.min() < 0 or v.max() > 1):
        raise DatasetError(f"{where}: valves outside 0..1 (got {v.min()} .. {v.max()})")
    R = a["pose/rotation"].astype(np.float64)
    err = np.abs(np.einsum("...ji,...jk->...ik", R, R) - np.eye(3)).max()
    if err > _ROTATION_TOL or np.any(np.linalg.det(R) < 0):
        raise DatasetError(f"{where}: pose/rotation is not a proper rotation (|R^T R - I| up to {err:.3g})")
    s = a["world/arclength"]
    if s.size > 1 and np.any(np.diff(s) < 0):
        raise DatasetError(f"{where}: world/arclength decreases")
    faces, V = a["world/mesh_faces"], sizes.get("V", 0)
    if faces.size and (faces.min() < 0 or faces.max() >= V):
        raise DatasetError(f"{where}: world/mesh_faces index outside 0..{V - 1}")


def _validate_arrays(arrays: dict, where: str, n_units: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    if not isinstance(arrays, dict):
        raise DatasetError(f"{where}: arrays must be a dict of feature path -> array")
    missing = [n for n in FEATURES if n not in arrays]
    if missing:
        raise DatasetError(f"{where}: missing feature(s) {', '.join(missing)}")
    unknown = sorted(set(arrays) - set(FEATURES))
    if unknown:
        raise DatasetError(f"{where}: unknown feature(s) {', '.join(unknown)} (the format is defined by FEATURES)")
    out = {name: _check_array(f, arrays[name], where) for name, f in FEATURES.items()}
    sizes = _resolve_dims(out, where, n_units)
    _check_semantics(out, sizes, where)
    return out, sizes


def _episode_attrs(attrs: dict, index: int, split: str, where: str) -> dict[str, str]:
    """The JSON-string file attributes of an episode."""
    if not isinstance(attrs, dict):
        raise DatasetError(f"{where}: attrs must be a dict")
    unknown = sorted(set(attrs) - {"world", "gait", "robot", "episode"})
    if unknown:
        raise DatasetError(f"{where}: unknown attribute(s) {', '.join(unknown)}; expected world, gait, robot, episode")
    for key in ("world", "gait", "robot"):
        if not isinstance(attrs.get(key), dict):
            raise DatasetError(f"{where}: attrs[{key!r}] must be a dict")
    world = attrs["world"]
    if not isinstance(world.get("name"), str) or not world["name"]:
        raise DatasetError(f"{where}: attrs['world'] needs a 'name' (world type)")
    if isinstance(world.get("seed"), bool) or not isinstance(world.get("seed"), (int, np.integer)):
        raise DatasetError(f"{where}: attrs['world'] needs an integer 'seed'")
    episode = dict(attrs.get("episode") or {})
    for key, value in (("index", index), ("split", split)):
        if key in episode and episode[key] != value:
            raise DatasetError(f"{where}: attrs['episode'][{key!r}] = {episode[key]!r} disagrees with {value!r}")
        episode[key] = value
    episode.setdefault("seed", None)
    out = {k: _dumps(attrs[k], f"{where}: attrs[{k!r}]") for k in ("world", "gait", "robot")}
    out["episode"] = _dumps(episode, f"{where}: attrs['episode']")
    out["format_version"] = json.dumps(FORMAT_VERSION)
    return out


# --------------------------------------------------------------------------- writing


def write_episode(root, index: int, arrays: dict, attrs: dict, split: str, *, n_units: int | None = None) -> dict:
    """Validate and write one episode file atomically; return its ``info.json`` entry.

    Parameters
    ----------
    root : path
        Dataset directory.
    index : int
        Episode index (>= 0); the file is ``episodes/episode_{index:06d}.h5``.
    arrays : dict[str, array]
        One array per :data:`FEATURES` path, e.g. ``"thread/reading"``: ``(T, U, 24)``,
        ``"contacts/start"``: ``(T+1,)``.  Arrays are cast to the feature dtype within their kind
        (float64 -> float32 is fine, float -> int is refused).
    attrs : dict
        ``{"world": {...name, seed...}, "gait": {...}, "robot": {...}, "episode": {...seed...}}``;
        ``episode`` is optional and gets ``index`` and ``split`` added.
    split : str
        ``"train"``, ``"val"`` or ``"test"``.
    n_units : int, optional
        Expected number of units (e.g. ``info["n_units"]``); checked if given.

    Returns
    -------
    dict
        ``{"index", "file", "world", "world_seed", "split", "n_frames", "n_contacts", "duration_s",
        "sha256"}``: pass it to :func:`add_episode`.

    Raises
    ------
    DatasetError
        On any shape, dtype, NaN or content problem; nothing is written then.
    """
    root = Path(root)
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise DatasetError(f"{root}: episode index must be a non-negative integer, got {index!r}")
    index = int(index)
    rel = episode_file(index)
    path = root / rel
    where = str(path)
    if split not in SPLITS:
        raise DatasetError(f"{where}: unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    data, sizes = _validate_arrays(arrays, where, n_units)
    file_attrs = _episode_attrs(attrs, index, split, where)

    import h5py  # here, so that reading info.json needs no HDF5

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as h5:
            for k, v in file_attrs.items():
                h5.attrs[k] = v
            for name, f in FEATURES.items():
                a = data[name]
                kw = {"compression": "gzip", "compression_opts": 4, "shuffle": True} if a.size >= _COMPRESS_MIN else {}
                ds = h5.create_dataset(name, data=a, **kw)
                ds.attrs["unit"] = f.unit
        _fsync(tmp)
        digest = _sha256(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    t = data["time"]
    T = sizes["T"]
    dt = float(np.median(np.diff(t))) if T > 1 else 0.0
    world = attrs["world"]
    entry = {"index": index, "file": rel, "world": str(world["name"]), "world_seed": int(world["seed"]),
             "split": split, "n_frames": T, "n_contacts": sizes.get("C", 0),
             "duration_s": round(T * dt, 9), "sha256": digest}
    log.debug("wrote %s (%d frames, %d contacts)", path, T, entry["n_contacts"])
    return entry


def write_info(root, info: dict) -> None:
    """Write ``root/info.json`` atomically (temporary file + ``os.replace``)."""
    root = Path(root)
    path = root / INFO_FILE
    text = _dumps(info, str(path), indent=1)
    root.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text + "\n", fsync=True)


def feature_table(n_units: int) -> dict:
    """The ``features`` block of ``info.json``, from :data:`FEATURES`."""
    return {name: f.to_info(int(n_units)) for name, f in FEATURES.items()}


def init_dataset(root, generator: dict, rate_hz: float, n_units: int, sensor: dict, *, exist_ok: bool = False) -> dict:
    """Create a dataset directory with an empty index and write its ``info.json``.

    Parameters
    ----------
    root : path
        Dataset directory (created).
    generator : dict
        Free description of what produced the data (package version, config ...).
    rate_hz : float
        Frame rate, Hz.
    n_units : int
        Units per robot.
    sensor : dict
        ``SensorModel.to_dict()`` plus ``"level"``.
    exist_ok : bool
        If ``info.json`` already exists: False raises; True loads it (resume) after checking that
        rate, unit count and sensor agree.

    Returns
    -------
    dict
        The index (``info.json`` content).
    """
    root = Path(root)
    rate_hz = float(rate_hz)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise DatasetError(f"{root}: rate_hz must be positive, got {rate_hz!r}")
    if isinstance(n_units, bool) or not isinstance(n_units, (int, np.integer)) or n_units < 1:
        raise DatasetError(f"{root}: n_units must be a positive integer, got {n_units!r}")
    if not isinstance(generator, dict) or not isinstance(sensor, dict):
        raise DatasetError(f"{root}: generator and sensor must be dicts")
    info = {"format": FORMAT, "format_version": FORMAT_VERSION, "generator": generator, "rate_hz": rate_hz,
            "n_units": int(n_units), "sensor": sensor, "features": feature_table(int(n_units)),
            "episodes": [], "splits": {s: [] for s in SPLITS}}
    info = json.loads(_dumps(info, str(root / INFO_FILE)))  # normalise numpy scalars, refuse NaN
    if (root / INFO_FILE).exists():
        if not exist_ok:
            raise DatasetError(f"{root / INFO_FILE}: dataset already exists (use load_info to resume)")
        old = load_info(root)
        if old["format_version"] != FORMAT_VERSION:
            raise DatasetError(f"{root / INFO_FILE}: existing dataset is format_version {old['format_version']}, "
                               f"this writer makes {FORMAT_VERSION}; cannot resume into it")
        for key in ("rate_hz", "n_units", "sensor"):
            if old[key] != info[key]:
                raise DatasetError(f"{root / INFO_FILE}: existing dataset has {key} = {old[key]!r}, "
                                   f"not {info[key]!r}; cannot resume into it")
        return old
    (root / EPISODE_DIR).mkdir(parents=True, exist_ok=True)
    write_info(root, info)
    return info


def add_episode(info: dict, entry: dict) -> dict:
    """Add (or replace, same index) an episode entry in ``info`` and record its world seed's split.

    Raises :class:`DatasetError` if the world seed already belongs to another split (a leak).
    Returns ``info`` (modified in place); call :func:`write_info` to persist it.
    """
    seed, split = int(entry["world_seed"]), entry["split"]
    if split not in SPLITS:
        raise DatasetError(f"{entry.get('file', '?')}: unknown split {split!r}")
    episodes = [e for e in info["episodes"] if e["index"] != entry["index"]]
    for other in SPLITS:
        if other != split and any(e["world_seed"] == seed for e in episodes if e["split"] == other):
            raise DatasetError(f"{entry.get('file', '?')}: world seed {seed} is already in split {other!r}, "
                               f"cannot add it to {split!r} (split leak)")
    episodes.append(dict(entry))
    episodes.sort(key=lambda e: e["index"])
    info["episodes"] = episodes
    info["splits"] = {s: sorted({int(e["world_seed"]) for e in episodes if e["split"] == s}) for s in SPLITS}
    return info


# --------------------------------------------------------------------------- reading


_INFO_KEYS = ("format", "format_version", "generator", "rate_hz", "n_units", "sensor", "features", "episodes", "splits")
_ENTRY_KEYS = ("index", "file", "world", "world_seed", "split", "n_frames", "duration_s", "sha256")


def load_info(root) -> dict:
    """Read and check ``root/info.json``; raise :class:`DatasetError` if missing, corrupt or of another version."""
    from .io import read_json

    path = Path(root) / INFO_FILE
    try:
        info = read_json(path, "not a dataset directory?")
    except ValueError as exc:
        raise DatasetError(str(exc)) from None
    if not isinstance(info, dict) or info.get("format") != FORMAT:
        raise DatasetError(f"{path}: not a {FORMAT} dataset (format = {info.get('format') if isinstance(info, dict) else None!r})")
    if info.get("format_version") != FORMAT_VERSION and info.get("format_version") not in STALE_FEATURES:
        raise DatasetError(f"{path}: unsupported format_version {info.get('format_version')!r} "
                           f"(this reader handles {_readable()})")
    missing = [k for k in _INFO_KEYS if k not in info]
    if missing:
        raise DatasetError(f"{path}: missing key(s) {', '.join(missing)}")
    _check_info_types(info, path)
    return info


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_info_types(info: dict, path: Path) -> None:
    """The types of ``info.json``'s fields and episode entries (a hand-edited file fails here, in one line)."""
    for key, ok, what in (("n_units", lambda v: _is_int(v) and v >= 1, "a positive integer"),
                          ("rate_hz", lambda v: _is_number(v) and v > 0, "a positive number"),
                          ("generator", lambda v: isinstance(v, dict), "an object"),
                          ("sensor", lambda v: isinstance(v, dict), "an object"),
                          ("features", lambda v: isinstance(v, dict), "an object"),
                          ("splits", lambda v: isinstance(v, dict), "an object"),
                          ("episodes", lambda v: isinstance(v, list), "a list")):
        if not ok(info[key]):
            raise DatasetError(f"{path}: {key!r} must be {what}, got {info[key]!r:.60}")
    for k, e in enumerate(info["episodes"]):
        if not isinstance(e, dict) or any(key not in e for key in _ENTRY_KEYS):
            raise DatasetError(f"{path}: episode entry {k} lacks one of {', '.join(_ENTRY_KEYS)}")
        for key, ok, what in (("index", _is_int, "an integer"), ("world_seed", _is_int, "an integer"),
                              ("n_frames", lambda v: _is_int(v) and v >= 0, "a non-negative integer"),
                              ("file", lambda v: isinstance(v, str) and v != "", "a file name"),
                              ("world", lambda v: isinstance(v, str), "a world name"),
                              ("split", lambda v: v in SPLITS, f"one of {', '.join(SPLITS)}"),
                              ("duration_s", _is_number, "a number")):
            if not ok(e[key]):
                raise DatasetError(f"{path}: episode entry {k}: {key!r} must be {what}, got {e[key]!r:.60}")


def _open_h5(path: Path):
    import h5py

    if not path.is_file():
        raise DatasetError(f"{path}: file not found")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({str(exc).splitlines()[0]})") from None


def _h5_array(h5, name: str, path: Path):
    """The HDF5 dataset ``name`` of an open episode file (:class:`DatasetError` if absent or a group)."""
    import h5py

    if name not in h5:
        raise DatasetError(f"{path}: missing dataset {name!r}")
    obj = h5[name]
    if not isinstance(obj, h5py.Dataset):
        raise DatasetError(f"{path}: {name!r} is a group, not an array")
    return obj


def _read_attrs(h5, path: Path) -> dict:
    out = {}
    for key in ATTR_KEYS:
        if key not in h5.attrs:
            raise DatasetError(f"{path}: missing file attribute {key!r}")
        raw = h5.attrs[key]
        if isinstance(raw, bytes):
            raw = raw.decode()
        try:
            out[key] = json.loads(str(raw))
        except json.JSONDecodeError:
            raise DatasetError(f"{path}: file attribute {key!r} is not JSON") from None
        if key != "format_version" and not isinstance(out[key], dict):
            raise DatasetError(f"{path}: file attribute {key!r} must be a JSON object, got {type(out[key]).__name__}")
    if out["format_version"] != FORMAT_VERSION and out["format_version"] not in STALE_FEATURES:
        raise DatasetError(f"{path}: unsupported format_version {out['format_version']!r} (this reader handles {_readable()})")
    return out


def _readable() -> str:
    return ", ".join(str(v) for v in sorted({FORMAT_VERSION, *STALE_FEATURES}))


def _stale(version, names) -> list:
    """The requested features that a dataset of ``version`` may not give."""
    prefixes = STALE_FEATURES.get(version, ())
    return [n for n in names if n.startswith(prefixes)] if prefixes else []


class Dataset:
    """Read access to a dataset directory.

    Parameters
    ----------
    root : path
        Dataset directory; its ``info.json`` is read and checked at once.

    Examples
    --------
    >>> ds = Dataset("out/crawl")                                  # doctest: +SKIP
    >>> ep = ds.load(ds.episodes("train")[0]["index"], ["thread/reading", "valves"])  # doctest: +SKIP
    >>> ep["thread/reading"].shape                                 # doctest: +SKIP
    (500, 5, 24)
    """

    def __init__(self, root) -> None:
        self.root = Path(root)
        self.info = load_info(self.root)
        self._by_index = {int(e["index"]): e for e in self.info["episodes"]}

    def __len__(self) -> int:
        return len(self.info["episodes"])

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, {len(self)} episodes, {self.n_frames()} frames)"

    @property
    def rate_hz(self) -> float:
        """Frame rate, Hz."""
        return float(self.info["rate_hz"])

    def episodes(self, split: str | None = None) -> list[dict]:
        """Index entries (all, or those of one split), in index order."""
        if split is not None and split not in SPLITS:
            raise DatasetError(f"{self.root / INFO_FILE}: unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        return [dict(e) for e in self.info["episodes"] if split is None or e["split"] == split]

    def n_frames(self, split: str | None = None) -> int:
        """Total frames (all, or of one split)."""
        return int(sum(e["n_frames"] for e in self.episodes(split)))

    def path(self, index: int) -> Path:
        """Absolute path of an episode file."""
        if int(index) not in self._by_index:
            raise DatasetError(f"{self.root / INFO_FILE}: no episode with index {index}")
        return self.root / self._by_index[int(index)]["file"]

    def load(self, index: int, features: Iterable[str] | None = None, verify: bool = False) -> dict:
        """Arrays of one episode.

        Parameters
        ----------
        index : int
            Episode index (``entry["index"]``).
        features : iterable of str, optional
            Feature paths to read (default all of :data:`FEATURES` this dataset's version gives:
            a version-2 dataset has no usable ``imu/*``, and asking for them raises).
        verify : bool
            First check the file's sha256 against ``info.json`` (:class:`DatasetError` on a mismatch).

        Returns
        -------
        dict
            ``{path: np.ndarray}`` in the stored dtypes, plus ``"attrs"``: the parsed file
            attributes ``{"world", "gait", "robot", "episode", "format_version"}``.
        """
        version = self.info["format_version"]
        if features is None:
            names = [n for n in FEATURES if not _stale(version, [n])]
        else:
            names = list(features)
        unknown = [n for n in names if n not in FEATURES]
        if unknown:
            raise DatasetError(f"{self.root}: unknown feature(s) {', '.join(unknown)}")
        stale = _stale(version, names)
        if stale:
            raise DatasetError(f"{self.root}: {', '.join(stale)} of format_version {version} came from MuJoCo's "
                               f"accelerometer, which does not integrate to the motion; regenerate the dataset")
        path = self.path(index)
        if verify:
            if not path.is_file():
                raise DatasetError(f"{path}: episode file missing")
            digest, want = _sha256(path), str(self._by_index[int(index)].get("sha256"))
            if digest != want:
                raise DatasetError(f"{path}: checksum mismatch (sha256 {digest[:12]}..., info.json says {want[:12]}...)")
        h5 = _open_h5(path)
        try:
            with h5:
                out = {"attrs": _read_attrs(h5, path)}
                for n in names:
                    out[n] = _h5_array(h5, n, path)[()]
        except OSError as exc:
            raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({str(exc).splitlines()[0]})") from None
        return out

    def __iter__(self):
        """Iterate over all episodes, loading each fully."""
        for e in self.info["episodes"]:
            yield self.load(e["index"])


# --------------------------------------------------------------------------- validation of a whole dataset


def _stats_update(acc: dict, name: str, a: np.ndarray) -> None:
    s = acc.setdefault(name, {"min": math.inf, "max": -math.inf, "sum": 0.0, "count": 0, "nan": 0})
    if a.dtype.kind == "f":
        s["nan"] += int(np.count_nonzero(np.isnan(a)))
    if a.size == 0:
        return
    a64 = a.astype(np.float64)
    s["min"] = min(s["min"], float(np.nanmin(a64)) if s["nan"] < a.size else math.inf)
    s["max"] = max(s["max"], float(np.nanmax(a64)) if s["nan"] < a.size else -math.inf)
    s["sum"] += float(np.nansum(a64))
    s["count"] += int(np.count_nonzero(~np.isnan(a64)))


def _geometry_key(world: dict) -> str:
    """What fixes a world's geometry: its name and parameters (start excluded), plus the seed for
    the worlds whose shape depends on it (``simdata.worlds.seed_matters``: pipes, caves, and walls
    and channels with a seeded spacing profile)."""
    from .worlds import seed_matters

    params = {k: v for k, v in (world.get("params") or {}).items() if k != "start_s"}
    seed = world.get("seed") if seed_matters(world.get("name"), params) else None
    return json.dumps([world.get("name"), params, seed], sort_keys=True, default=str)


def inspect_dataset(root, verify_checksums: bool = True) -> dict:
    """Check a whole dataset and summarise it.

    Checks ``info.json`` (format, version, feature table equal to :data:`FEATURES`), every
    episode file (present, readable HDF5, checksum, datasets and dtypes, shapes consistent with
    the entry and ``n_units``, no NaN, content rules of :func:`write_episode`, attributes agreeing
    with the entry) and the splits (no world seed in two splits).

    Parameters
    ----------
    root : path
        Dataset directory.
    verify_checksums : bool
        Recompute each file's sha256 and compare it with ``info.json``.

    Returns
    -------
    dict
        ``{"root", "format_version", "rate_hz", "n_units", "sensor", "n_episodes", "episodes":
        {split: n}, "worlds": {world: n}, "episodes_by_split_world": {split: {world: n}},
        "world_seeds": {split: n}, "shared_geometry": {"train&val"|"train&test"|"val&test": n},
        "frames": {split: n}, "total_frames", "total_seconds",
        "n_contacts", "features": {path: {"min", "max", "mean", "count", "nan"}}, "nan_total",
        "checksums": "verified" | "skipped"}``.

    Raises
    ------
    DatasetError
        On the first problem found, with a one-line message naming the file.
    """
    root = Path(root)
    info = load_info(root)
    info_path = root / INFO_FILE
    n_units = info["n_units"]
    def layout(table):  # descriptions may be reworded within a version; the layout may not
        return {n: {k: v for k, v in e.items() if k != "description"} if isinstance(e, dict) else e
                for n, e in table.items()}

    if layout(info["features"]) != layout(feature_table(n_units)):
        want = layout(feature_table(n_units))
        have = layout(info["features"])
        diff = sorted(set(have) ^ set(want)) or [n for n in want if have.get(n) != want[n]]
        raise DatasetError(f"{info_path}: feature table does not match format version {FORMAT_VERSION} "
                           f"(differs in {', '.join(diff)})")
    # split leak: entries and the splits block
    owner: dict[int, str] = {}
    for e in info["episodes"]:
        if e["split"] not in SPLITS:
            raise DatasetError(f"{info_path}: {e['file']} has unknown split {e['split']!r}")
        prev = owner.setdefault(int(e["world_seed"]), e["split"])
        if prev != e["split"]:
            raise DatasetError(f"{info_path}: split leak: world seed {e['world_seed']} is in both {prev!r} and {e['split']!r}")
    seen: dict[int, str] = {}
    for s, seeds in info["splits"].items():
        if s not in SPLITS:
            raise DatasetError(f"{info_path}: unknown split {s!r} in 'splits'")
        for seed in seeds:
            if seed in seen and seen[seed] != s:
                raise DatasetError(f"{info_path}: split leak: world seed {seed} is in both {seen[seed]!r} and {s!r}")
            seen[seed] = s
            if owner.get(seed, s) != s:
                raise DatasetError(f"{info_path}: split leak: world seed {seed} listed under {s!r} but its episodes are in {owner[seed]!r}")
    indices = [e["index"] for e in info["episodes"]]
    if len(set(indices)) != len(indices):
        raise DatasetError(f"{info_path}: duplicate episode indices")

    stats: dict[str, dict] = {}
    geometry: dict[str, set] = {}
    summary = {"root": str(root), "format_version": info["format_version"], "rate_hz": info["rate_hz"],
               "n_units": n_units, "sensor": info["sensor"], "n_episodes": len(info["episodes"]),
               "episodes": {s: 0 for s in SPLITS}, "worlds": {}, "episodes_by_split_world": {s: {} for s in SPLITS},
               "world_seeds": {s: 0 for s in SPLITS}, "frames": {s: 0 for s in SPLITS},
               "total_frames": 0, "total_seconds": 0.0, "n_contacts": 0,
               "checksums": "verified" if verify_checksums else "skipped"}
    for e in info["episodes"]:
        rel = e["file"]
        if Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise DatasetError(f"{info_path}: episode file {rel!r} is outside the dataset")
        path = root / rel
        h5 = _open_h5(path)
        try:
            with h5:
                attrs = _read_attrs(h5, path)
                arrays = {}
                for name, f in FEATURES.items():
                    a = _h5_array(h5, name, path)
                    if a.dtype != np.dtype(f.dtype):
                        raise DatasetError(f"{path}: {name} has dtype {a.dtype}, expected {f.dtype}")
                    arrays[name] = a[()]
        except OSError as exc:
            raise DatasetError(f"{path}: truncated or corrupt HDF5 file ({str(exc).splitlines()[0]})") from None
        if verify_checksums:
            digest = _sha256(path)
            if digest != e["sha256"]:
                raise DatasetError(f"{path}: checksum mismatch (sha256 {digest[:12]}..., info.json says {str(e['sha256'])[:12]}...)")
        for name, a in arrays.items():
            _stats_update(stats, name, a)
            if stats[name]["nan"]:
                raise DatasetError(f"{path}: {name} contains {stats[name]['nan']} NaN value(s)")
        _, sizes = _validate_arrays(arrays, str(path), n_units)
        if sizes["T"] != e["n_frames"]:
            raise DatasetError(f"{path}: {sizes['T']} frames but info.json says {e['n_frames']}")
        ep = attrs["episode"]
        if ep.get("index") != e["index"] or ep.get("split") != e["split"]:
            raise DatasetError(f"{path}: file attributes say index {ep.get('index')!r}, split {ep.get('split')!r}; "
                               f"info.json says {e['index']!r}, {e['split']!r}")
        if attrs["world"].get("seed") != e["world_seed"] or attrs["world"].get("name") != e["world"]:
            raise DatasetError(f"{path}: world attribute disagrees with info.json ({attrs['world'].get('name')!r} "
                               f"seed {attrs['world'].get('seed')!r} vs {e['world']!r} seed {e['world_seed']!r})")
        t = arrays["time"]
        if t.size > 1:
            rate = 1.0 / float(np.median(np.diff(t)))
            if abs(rate - info["rate_hz"]) > 1e-6 * info["rate_hz"] + 1e-6:
                raise DatasetError(f"{path}: frame rate {rate:.6g} Hz, info.json says {info['rate_hz']} Hz")
        split, world = e["split"], e["world"]
        geometry.setdefault(split, set()).add(_geometry_key(attrs["world"]))
        summary["episodes"][split] += 1
        summary["worlds"][world] = summary["worlds"].get(world, 0) + 1
        by = summary["episodes_by_split_world"][split]
        by[world] = by.get(world, 0) + 1
        summary["frames"][split] += sizes["T"]
        summary["total_frames"] += sizes["T"]
        summary["total_seconds"] = round(summary["total_seconds"] + float(e["duration_s"]), 9)
        summary["n_contacts"] += sizes.get("C", 0)
    for s in SPLITS:
        summary["world_seeds"][s] = len({e["world_seed"] for e in info["episodes"] if e["split"] == s})
    # the same geometry in two splits would make "unseen" worlds seen (e.g. two flat walls of one spacing)
    summary["shared_geometry"] = {f"{a}&{b}": len(geometry.get(a, set()) & geometry.get(b, set()))
                                  for a, b in (("train", "val"), ("train", "test"), ("val", "test"))}
    summary["features"] = {
        name: {"min": (s["min"] if s["count"] else None), "max": (s["max"] if s["count"] else None),
               "mean": (s["sum"] / s["count"] if s["count"] else None), "count": s["count"], "nan": s["nan"]}
        for name, s in stats.items()}
    summary["nan_total"] = sum(s["nan"] for s in stats.values())
    feats = summary["features"]
    if feats.get("contact_truth/unit_force", {}).get("count"):
        ct = {k.split("/")[1]: feats[k] for k in feats if k.startswith("contact_truth/")}
        summary["contact_truth"] = {
            "unit_force_N": [ct["unit_force"]["min"], ct["unit_force"]["max"]],
            "bilateral_share": ct["bilateral"]["mean"],
            "pad_slip_mm_s": [1000 * ct["pad_slip"]["min"], 1000 * ct["pad_slip"]["max"]],
            "penetration_mm": [1000 * ct["penetration"]["min"], 1000 * ct["penetration"]["max"]]}
        summary["sanity"] = {"max_penetration_mm": 1000 * ct["penetration"]["max"],
                             "max_unit_force_N": ct["unit_force"]["max"],
                             "replaced_episodes": len(info.get("replaced", []))}
    log.info("%s: %d episodes, %d frames, %.1f s simulated", root, summary["n_episodes"],
             summary["total_frames"], summary["total_seconds"])
    return summary
