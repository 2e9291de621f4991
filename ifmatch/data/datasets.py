"""Loaders that turn a local copy of a public benchmark into :class:`ShapeRecord` / :class:`Dataset` objects.

Nothing is downloaded: every loader reads a folder the user already has, checks its layout and fails with a
one-line :class:`~ifmatch.errors.InputError` when it is not what the loader expects. Meshes are loaded
lazily (on first access of ``record.shape``); the small ground-truth files are read eagerly so a malformed
data set fails at once.

Ground truth is stored per shape as ``template_vertices``: for each point ``t`` of the reference (template)
topology, the index of the shape's vertex that corresponds to it. Two shapes ``a`` and ``b`` of one data set
then correspond through the template: vertex ``a.template_vertices[t]`` of ``a`` matches vertex
``b.template_vertices[t]`` of ``b``, for every template point ``t`` (the usual evaluation of the remeshed
benchmarks scores a map at exactly these points). Shapes that share one topology have
``template_vertices = arange(N)``.

Supported layouts
-----------------
FAUST registrations (:func:`load_faust_registrations`)
    ``root/training/registrations/tr_reg_XXX.ply`` (the official archive) or the files directly in ``root``.
    All registrations share one topology (6890 vertices), so ``template_vertices = arange(N)``.
    Standard split: shapes 0-79 train, 80-99 test.
FAUST_r / SCAPE_r remeshed (:func:`load_remeshed`)
    ``.off`` meshes in ``root/shapes`` (or ``root/off``, ``root/off_2``) and, for each mesh, a ``.vts`` file
    of the same stem in ``root/correspondences`` (or ``root/corres``): line ``t`` holds the **1-based**
    index of the mesh vertex that corresponds to vertex ``t`` of the original template (FAUST: the
    6890-vertex registration topology; SCAPE: the 12500-vertex SCAPE topology), so every ``.vts`` of a data
    set has the same length; converted to 0-based here. Splits by the number in the file name:
    FAUST_r 0-79 train / 80-99 test; SCAPE_r 0-50 train / 51-70 test (the usual protocol of the
    remeshed benchmarks, e.g. GeomFmaps and its successors).
SHREC'19 connectivity track (:func:`load_shrec19`, :func:`shrec19_pairs`, :func:`load_pair_map`)
    Meshes named by number (``1.obj`` ... ``44.obj``, or ``.off``/``.ply``) in ``root``, ``root/off``,
    ``root/obj``, ``root/meshes``, ``root/models`` or ``root/shapes``. Ground truth per *pair*: a file
    ``x_y.txt`` or ``x_y.map`` in ``root/FARMgt_txt``, ``root/corres``, ``root/groundtruth``, ``root/gt``,
    ``root/maps`` or ``root``, with one **1-based** index per line: line ``k`` gives the vertex of shape
    ``y`` that corresponds to vertex ``k`` of shape ``x`` (so in this package's naming it is ``p2p_yx``:
    for each vertex of ``x``, an index into ``y``). This is the format of the track's official
    evaluation code (``FARMgt_txt/x_y.txt``, read by MATLAB and used directly as 1-based indices into
    shape ``y``) and of the remeshed SHREC19_r (``corres/x_y.map``). The official pair list,
    ``PAIRS_list_SHREC19_connectivity.txt`` (``x,y`` per line, 430 pairs), is used when present;
    otherwise the pairs are the ground-truth files found. Shape 40 is a partial scan
    (:data:`SHREC19_PARTIAL`); many papers leave its pairs out (``exclude=SHREC19_PARTIAL``).
Shared topology, SMAL style (:func:`load_shared_topology`)
    Any folder of meshes with identical face arrays (e.g. samples of the SMAL model);
    ``template_vertices = arange(N)``. Optional ``train.txt`` / ``test.txt`` (one name per line) set
    the splits.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple, Sequence

import numpy as np

from ifmatch.errors import InputError
from ifmatch.data.io import Shape, load_mesh

__all__ = [
    "ShapeRecord",
    "Dataset",
    "PairRecord",
    "FAUST_N_TRAIN",
    "REMESHED_SPLITS",
    "SHREC19_PARTIAL",
    "SHREC19_PAIRS_FILE",
    "load_faust_registrations",
    "load_remeshed",
    "load_vts",
    "load_shrec19",
    "shrec19_pairs",
    "shrec19_gt_files",
    "load_pair_map",
    "load_shared_topology",
]

FAUST_N_TRAIN = 80
"""FAUST registrations 0..79 are the training set, 80..99 the test set."""

REMESHED_SPLITS: dict[str, int] = {"faust_r": 80, "scape_r": 51}
"""Remeshed data sets: shapes numbered below this value are train, the rest test."""

SHREC19_PARTIAL: tuple[str, ...] = ("40",)
"""SHREC'19 shape 40 is a partial scan; pass ``exclude=SHREC19_PARTIAL`` to leave its pairs out."""

SHREC19_PAIRS_FILE = "PAIRS_list_SHREC19_connectivity.txt"

_SPLITS = ("all", "train", "test")
_MESH_EXTS = (".off", ".obj", ".ply")


# ----------------------------------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------------------------------
@dataclass
class ShapeRecord:
    """One shape of a data set: where it is, its ground truth, its split; the mesh is loaded lazily.

    Attributes
    ----------
    name : str
        Unique within its data set (usually the file stem).
    path : Path
        The mesh file.
    template_vertices : (T,) int64 array or None
        For each template (reference) point, the index of the shape's vertex that corresponds to it: the
        ground truth. None when the data set has no per-shape ground truth (SHREC'19: it is per pair).
    split : str
        ``"train"``, ``"test"`` or ``""`` (no split).
    shape : Shape
        The mesh, loaded from ``path`` on first access (and checked against ``template_vertices``).
    """

    name: str
    path: Path
    template_vertices: np.ndarray | None = None
    split: str = ""
    _shape: Shape | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.split not in ("train", "test", ""):
            raise InputError(f"record {self.name!r}: split must be 'train', 'test' or '', got {self.split!r}")
        if self.template_vertices is not None:
            tv = np.asarray(self.template_vertices)
            if tv.ndim != 1 or not np.issubdtype(tv.dtype, np.integer):
                raise InputError(f"record {self.name!r}: template_vertices must be a 1-D integer array")
            if tv.size and tv.min() < 0:
                raise InputError(f"record {self.name!r}: template_vertices has negative entries")
            self.template_vertices = tv.astype(np.int64)
        if self._shape is not None:
            self._check(self._shape)

    @property
    def shape(self) -> Shape:
        """The mesh (loaded and cached on first access)."""
        if self._shape is None:
            s = load_mesh(self.path)
            self._check(s)
            s.name = self.name
            self._shape = s
        return self._shape

    @property
    def is_loaded(self) -> bool:
        """Whether the mesh has been loaded already."""
        return self._shape is not None

    def unload(self) -> None:
        """Forget the cached mesh (it is reloaded on the next access)."""
        self._shape = None

    def _check(self, s: Shape) -> None:
        tv = self.template_vertices
        if tv is not None and tv.size and tv.max() >= s.n_vertices:
            raise InputError(f"{self.path}: mesh has {s.n_vertices} vertices but its ground truth names vertex "
                             f"{int(tv.max()) + 1} (1-based)")


@dataclass
class Dataset:
    """An ordered collection of :class:`ShapeRecord` s.

    Indexing by ``int`` gives the i-th record, by ``str`` the record of that name.
    """

    name: str
    root: Path
    records: list[ShapeRecord]

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        names = [r.name for r in self.records]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise InputError(f"data set {self.name!r}: duplicate shape names {dup[:5]}")
        self._by_name = {r.name: r for r in self.records}

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[ShapeRecord]:
        return iter(self.records)

    def __getitem__(self, key: int | str) -> ShapeRecord:
        if isinstance(key, str):
            try:
                return self._by_name[key]
            except KeyError:
                raise InputError(f"data set {self.name!r} has no shape named {key!r}") from None
        return self.records[key]

    def __contains__(self, key: object) -> bool:
        return key in self._by_name

    @property
    def names(self) -> list[str]:
        """Record names, in order."""
        return [r.name for r in self.records]

    def subset(self, split: str) -> "Dataset":
        """The records of one split (``"train"``, ``"test"``), or all of them for ``"all"``."""
        split = _check_split(split)
        if split == "all":
            return self
        return Dataset(f"{self.name}[{split}]", self.root, [r for r in self.records if r.split == split])


class PairRecord(NamedTuple):
    """A SHREC'19 evaluation pair: ``gt_path`` maps each vertex of ``source`` to a vertex of ``target``."""

    source: str
    target: str
    gt_path: Path


# ----------------------------------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------------------------------
def _check_split(split: str) -> str:
    if split not in _SPLITS:
        raise InputError(f"split must be one of {', '.join(_SPLITS)}; got {split!r}")
    return split


def _check_root(root: str | Path, what: str) -> Path:
    p = Path(root)
    if not p.exists():
        raise InputError(f"{p}: {what} folder does not exist")
    if not p.is_dir():
        raise InputError(f"{p}: {what} root must be a folder")
    return p


def _natural_key(s: str) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def _first_dir(root: Path, candidates: Sequence[str], want: str) -> Path | None:
    """The first candidate subfolder (or root for ``""``) holding files that match ``want`` (a glob)."""
    for c in candidates:
        d = root / c if c else root
        if d.is_dir() and any(d.glob(want)):
            return d
    return None


def _read_indices(path: Path, one_based: bool) -> np.ndarray:
    """One integer per line (integral floats such as ``12.0`` accepted); returns 0-based int64."""
    if not path.is_file():
        raise InputError(f"{path}: no such index file")
    vals: list[int] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            s = line.strip()
            if not s:
                continue
            toks = s.replace(",", " ").split()
            if len(toks) != 1:
                raise InputError(f"{path}: line {lineno} has {len(toks)} columns, expected one index per line")
            try:
                v = int(toks[0])
            except ValueError:
                try:
                    f = float(toks[0])
                except ValueError:
                    raise InputError(f"{path}: line {lineno} is not an integer: {s[:40]!r}") from None
                if not np.isfinite(f) or f != int(f):
                    raise InputError(f"{path}: line {lineno} is not an integer: {s[:40]!r}") from None
                v = int(f)
            vals.append(v)
    if not vals:
        raise InputError(f"{path}: empty index file")
    a = np.asarray(vals, dtype=np.int64)
    if one_based:
        if a.min() < 1:
            raise InputError(f"{path}: expected 1-based indices but found {a.min()} "
                             f"(line {int(np.argmin(a)) + 1}); is the file 0-based?")
        a = a - 1
    elif a.min() < 0:
        raise InputError(f"{path}: negative index {a.min()} at line {int(np.argmin(a)) + 1}")
    return a


def _ply_vertex_count(path: Path) -> int | None:
    """Vertex count from a PLY header (None if it cannot be read; the full load then reports why)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return None
    m = re.search(rb"element\s+vertex\s+(\d+)", head)
    return int(m.group(1)) if m else None


# ----------------------------------------------------------------------------------------------------------
# FAUST registrations
# ----------------------------------------------------------------------------------------------------------
_FAUST_RE = re.compile(r"^tr_reg_(\d{3})\.ply$")


def load_faust_registrations(root: str | Path, split: str = "all") -> Dataset:
    """The FAUST training registrations ``tr_reg_000.ply`` ... ``tr_reg_099.ply``.

    Parameters
    ----------
    root : path
        The FAUST folder (with ``training/registrations/``) or the folder holding the ``.ply`` files.
    split : {"all", "train", "test"}
        Shapes 0-79 are train, 80-99 test (:data:`FAUST_N_TRAIN`).

    Returns
    -------
    Dataset
        Records named ``tr_reg_XXX`` in numeric order; ``template_vertices = arange(N)`` with N read from
        the PLY header (shared topology), checked again when a mesh is loaded.

    Raises
    ------
    InputError
        Missing folder, no ``tr_reg_XXX.ply`` file, a bad split name.
    """
    split = _check_split(split)
    root = _check_root(root, "FAUST")
    folder = _first_dir(root, ["training/registrations", "registrations", ""], "tr_reg_*.ply")
    if folder is None:
        raise InputError(f"{root}: no tr_reg_XXX.ply files (looked in training/registrations/, registrations/ "
                         "and the folder itself)")
    records = []
    for p in sorted(folder.glob("tr_reg_*.ply")):
        m = _FAUST_RE.match(p.name)
        if not m:
            continue
        idx = int(m.group(1))
        n = _ply_vertex_count(p)
        v2t = np.arange(n, dtype=np.int64) if n is not None else None
        records.append(ShapeRecord(p.stem, p, v2t, "train" if idx < FAUST_N_TRAIN else "test"))
    if not records:
        raise InputError(f"{folder}: no file named like tr_reg_000.ply")
    return Dataset("faust", root, records).subset(split)


# ----------------------------------------------------------------------------------------------------------
# FAUST_r / SCAPE_r
# ----------------------------------------------------------------------------------------------------------
def load_vts(path: str | Path) -> np.ndarray:
    """Read a ``.vts`` correspondence file (one 1-based template index per line) as 0-based int64 (N,)."""
    return _read_indices(Path(path), one_based=True)


def load_remeshed(root: str | Path, name: str, split: str = "all") -> Dataset:
    """A remeshed benchmark (FAUST_r or SCAPE_r): ``.off`` meshes plus ``.vts`` template correspondences.

    Parameters
    ----------
    root : path
        Folder with ``shapes/`` (or ``off/``, ``off_2/``) and ``correspondences/`` (or ``corres/``).
    name : {"faust_r", "scape_r"}
        Case-insensitive; selects the split (see :data:`REMESHED_SPLITS`).
    split : {"all", "train", "test"}

    Returns
    -------
    Dataset
        Records in natural name order; ``template_vertices`` from each ``.vts`` (0-based); the split is
        decided by the last number in the file name (FAUST_r: < 80 train; SCAPE_r: < 51 train).

    Raises
    ------
    InputError
        Unknown ``name``, missing folders, a mesh without ``.vts`` file, a malformed ``.vts``, ``.vts`` files
        of different lengths, a file name without a number.
    """
    key = str(name).lower()
    if key not in REMESHED_SPLITS:
        raise InputError(f"unknown remeshed data set {name!r}; expected one of {', '.join(REMESHED_SPLITS)}")
    split = _check_split(split)
    root = _check_root(root, key)
    shapes_dir = None
    for ext in _MESH_EXTS:
        shapes_dir = _first_dir(root, ["shapes", "off", "off_2"], f"*{ext}")
        if shapes_dir is not None:
            mesh_ext = ext
            break
    if shapes_dir is None:
        raise InputError(f"{root}: no meshes in shapes/, off/ or off_2/ (expected .off files)")
    corr_dir = _first_dir(root, ["correspondences", "corres"], "*.vts")
    if corr_dir is None:
        raise InputError(f"{root}: no .vts files in correspondences/ or corres/")
    n_train = REMESHED_SPLITS[key]
    records = []
    for p in sorted(shapes_dir.glob(f"*{mesh_ext}"), key=lambda q: _natural_key(q.stem)):
        nums = re.findall(r"\d+", p.stem)
        if not nums:
            raise InputError(f"{p}: file name has no shape number, cannot assign a split")
        vts = corr_dir / f"{p.stem}.vts"
        if not vts.is_file():
            raise InputError(f"{p}: no correspondence file {vts.name} in {corr_dir}")
        records.append(ShapeRecord(p.stem, p, load_vts(vts), "train" if int(nums[-1]) < n_train else "test"))
    lengths = {len(r.template_vertices) for r in records}
    if len(lengths) > 1:
        odd = next(r for r in records if len(r.template_vertices) != len(records[0].template_vertices))
        raise InputError(f"{corr_dir}: {odd.name}.vts has {len(odd.template_vertices)} lines but "
                         f"{records[0].name}.vts {len(records[0].template_vertices)} (one line per template "
                         "vertex in every file)")
    return Dataset(key, root, records).subset(split)


# ----------------------------------------------------------------------------------------------------------
# SHREC'19
# ----------------------------------------------------------------------------------------------------------
_SHREC_MESH_DIRS = ["off", "obj", "meshes", "models", "shapes", ""]
_SHREC_GT_DIRS = ["FARMgt_txt", "corres", "groundtruth", "gt", "maps", ""]
_PAIR_RE = re.compile(r"^(\d+)_(\d+)\.(map|txt)$")


def _shrec19_meshes(root: Path) -> dict[str, Path]:
    for c in _SHREC_MESH_DIRS:
        d = root / c if c else root
        if not d.is_dir():
            continue
        found = {}
        for ext in _MESH_EXTS:
            for p in d.glob(f"*{ext}"):
                if p.stem.isdigit():
                    found.setdefault(str(int(p.stem)), p)
        if found:
            return dict(sorted(found.items(), key=lambda kv: int(kv[0])))
    raise InputError(f"{root}: no SHREC'19 meshes named by number (1.obj, 2.off, ...) in "
                     f"{', '.join(c + '/' for c in _SHREC_MESH_DIRS if c)} or the folder itself")


def load_shrec19(root: str | Path) -> Dataset:
    """The SHREC'19 connectivity-track meshes (all test shapes, different connectivities).

    Parameters
    ----------
    root : path
        See the module docstring for the accepted layouts.

    Returns
    -------
    Dataset
        Records named ``"1"``, ``"2"``, ... in numeric order, ``split="test"``, ``template_vertices=None``
        (ground truth is per pair: :func:`shrec19_pairs`, :func:`load_pair_map`).
    """
    root = _check_root(root, "SHREC'19")
    meshes = _shrec19_meshes(root)
    return Dataset("shrec19", root, [ShapeRecord(n, p, None, "test") for n, p in meshes.items()])


def shrec19_gt_files(root: str | Path) -> tuple[Path, dict[tuple[str, str], Path]]:
    """The SHREC'19 ground-truth folder and its pair files ``(source, target) -> x_y.txt`` (or ``.map``).

    Raises
    ------
    InputError
        No folder of :data:`_SHREC_GT_DIRS` (nor the root) holds an ``x_y.txt`` / ``x_y.map`` file.
    """
    root = _check_root(root, "SHREC'19")
    for c in _SHREC_GT_DIRS:
        d = root / c if c else root
        if d.is_dir() and any(_PAIR_RE.match(p.name) for p in d.iterdir()):
            files: dict[tuple[str, str], Path] = {}
            for p in d.iterdir():
                m = _PAIR_RE.match(p.name)
                if m:
                    files.setdefault((str(int(m.group(1))), str(int(m.group(2)))), p)
            return d, files
    raise InputError(f"{root}: no ground-truth pair files (x_y.txt or x_y.map) in "
                     f"{', '.join(c + '/' for c in _SHREC_GT_DIRS if c)} or the folder itself")


def _read_shrec_pair_list(pair_list: Path) -> list[tuple[str, str]]:
    pairs = []
    for lineno, line in enumerate(pair_list.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        toks = s.replace(",", " ").split()
        if len(toks) != 2 or not all(t.isdigit() for t in toks):
            raise InputError(f"{pair_list}: line {lineno} is not a pair of shape numbers: {s[:40]!r}")
        pairs.append((str(int(toks[0])), str(int(toks[1]))))
    return pairs


def shrec19_pairs(root: str | Path, *, exclude: Iterable[str] = (),
                  pairs: Sequence[tuple[str, str]] | None = None) -> list[PairRecord]:
    """The SHREC'19 evaluation pairs and their ground-truth map files.

    Parameters
    ----------
    root : path
    exclude : iterable of str
        Shape names whose pairs are left out (e.g. :data:`SHREC19_PARTIAL`).
    pairs : list of (source, target) shape names, optional
        The pairs to use instead of the official list (each must have its ground-truth file).

    Returns
    -------
    list of PairRecord
        ``(source, target, gt_path)``, in the order of ``pairs``, else of the official pair list when
        ``PAIRS_list_SHREC19_connectivity.txt`` (or ``pairs.txt``) is in ``root``, else in numeric order of
        the ground-truth files found. ``load_pair_map(gt_path)`` gives, for each vertex of ``source``, the
        0-based index of its match on ``target``.

    Raises
    ------
    InputError
        No ground-truth folder, a listed pair without its file, a pair naming a shape that has no mesh.
    """
    root = _check_root(root, "SHREC'19")
    meshes = _shrec19_meshes(root)
    gt_dir, files = shrec19_gt_files(root)
    pair_list = next((root / n for n in (SHREC19_PAIRS_FILE, "pairs.txt") if (root / n).is_file()), None)
    if pairs is not None:
        pairs = [(str(int(a)) if str(a).isdigit() else str(a), str(int(b)) if str(b).isdigit() else str(b))
                 for a, b in pairs]
        where = "the pairs given"
    elif pair_list is not None:
        pairs = _read_shrec_pair_list(pair_list)
        where = str(pair_list)
    else:
        pairs = sorted(files, key=lambda k: (int(k[0]), int(k[1])))
        where = ""
    missing = [p for p in pairs if p not in files]
    if missing:
        raise InputError(f"{where}: {len(missing)} listed pairs have no ground-truth file in {gt_dir} "
                         f"(first: {missing[0][0]}_{missing[0][1]})")
    skip = {str(int(e)) if str(e).isdigit() else str(e) for e in exclude}
    out = []
    for s, t in pairs:
        if s in skip or t in skip:
            continue
        for n in (s, t):
            if n not in meshes:
                raise InputError(f"{root}: pair {s}_{t} names shape {n}, which has no mesh file")
        out.append(PairRecord(s, t, files[(s, t)]))
    return out


def load_pair_map(
    path: str | Path, one_based: bool = True, *, n_source: int | None = None, n_target: int | None = None
) -> np.ndarray:
    """Read a pair ground-truth map (one index per line) as 0-based int64.

    Parameters
    ----------
    path : path
        ``x_y.txt`` / ``x_y.map``: line ``k`` is the vertex of ``y`` matching vertex ``k`` of ``x``.
    one_based : bool
        The SHREC'19 files are 1-based (MATLAB); a 0 in a file read as 1-based is an error.
    n_source, n_target : int, optional
        Vertex counts of ``x`` and ``y``; when given, the length and the range are checked.

    Returns
    -------
    (n_source,) int64 array
        For each source vertex, the target vertex index (0-based).
    """
    p = Path(path)
    m = _read_indices(p, one_based)
    if n_source is not None and len(m) != n_source:
        raise InputError(f"{p}: map has {len(m)} entries but the source shape has {n_source} vertices")
    if n_target is not None and m.max() >= n_target:
        raise InputError(f"{p}: map index {m.max() + int(one_based)} is past the {n_target} target vertices")
    return m


# ----------------------------------------------------------------------------------------------------------
# Shared topology (SMAL style)
# ----------------------------------------------------------------------------------------------------------
def _read_name_list(path: Path) -> list[str]:
    names = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        s = line.strip()
        if s:
            names.append(Path(s).stem)
    return names


def load_shared_topology(root: str | Path, pattern: str = "*.ply", *, name: str = "shared") -> Dataset:
    """A folder of meshes that all share one face array (vertex index = correspondence).

    Parameters
    ----------
    root : path
    pattern : str
        Glob for the mesh files, relative to ``root`` (natural sort order).
    name : str
        Name of the returned data set.

    Returns
    -------
    Dataset
        Records (meshes already loaded, since the faces are compared) with
        ``template_vertices = arange(N)``; split from ``root/train.txt`` / ``root/test.txt`` when present
        (one shape name per line; unlisted shapes get ``""``), else ``""``.

    Raises
    ------
    InputError
        Missing folder, no file matching ``pattern``, a file that is not a mesh, a mesh whose vertex
        count or faces differ from the first one's, a split file naming an unknown shape.
    """
    root = _check_root(root, "shared-topology")
    paths = sorted((p for p in root.glob(pattern) if p.is_file()), key=lambda q: _natural_key(q.name))
    if not paths:
        raise InputError(f"{root}: no file matches {pattern!r}")
    split_of: dict[str, str] = {}
    for sp in ("train", "test"):
        f = root / f"{sp}.txt"
        if f.is_file():
            for n in _read_name_list(f):
                if split_of.get(n, sp) != sp:
                    raise InputError(f"{root}: shape {n!r} is listed in both train.txt and test.txt")
                split_of[n] = sp
    records = []
    ref_faces = None
    ref_path = None
    for p in paths:
        s = load_mesh(p)
        if ref_faces is None:
            ref_faces, ref_path, n_ref = s.faces, p, s.n_vertices
        elif s.n_vertices != n_ref:
            raise InputError(f"{p}: has {s.n_vertices} vertices but {ref_path.name} has {n_ref}; "
                             "the meshes do not share a topology")
        elif s.faces.shape != ref_faces.shape or not np.array_equal(s.faces, ref_faces):
            if s.faces.shape != ref_faces.shape:
                why = f"{len(s.faces)} faces vs {len(ref_faces)}"
            else:
                why = f"first differing face {int(np.flatnonzero((s.faces != ref_faces).any(1))[0])}"
            raise InputError(f"{p}: faces differ from {ref_path.name} ({why}); the meshes do not share a topology")
        s.name = p.stem
        records.append(ShapeRecord(p.stem, p, np.arange(s.n_vertices, dtype=np.int64),
                                   split_of.get(p.stem, ""), _shape=s))
    unknown = sorted(set(split_of) - {r.name for r in records})
    if unknown:
        raise InputError(f"{root}: split files name shapes with no mesh: {unknown[:5]}")
    return Dataset(name, root, records)
