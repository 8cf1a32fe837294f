"""Named datasets for the commands: the real ones and their embedded synthetic stand-ins.

    train, val, test = splits("synthshapes40", root="data")

Embedded sets (generated into ``root/<folder>`` on first use, deterministic by seed; a set of other
than its default sizes into ``root/<folder>_<train>x<test>``, one of a generator seed other than 0
into ``..._seed<N>``, see :func:`embedded_folder`):
``synthshapes40`` (ModelNet40's HDF5 layout), ``flyingshapes3d`` (FlowNet3D's FlyingThings3D
npz), ``kittilike`` (FlowNet3D's kitti_rm_ground npz, frame 2 = frame 1's points moved by the
flow, as in those files; folder ``kittilike_flow``) and ``kittilike_sweeps`` (the same format and
scenes, frame 2 a second lidar sweep; folder ``kittilike_sweeps``). The KITTI-like folders are
named by their construction, so that a set of the other construction, or of the single
construction of earlier versions (which wrote the sweeps into ``kittilike``), is never read in its
place. Real sets read from ``root/<folder>``:
``modelnet40`` (``modelnet40_ply_hdf5_2048``), ``flyingthings3d``
(``data_processed_maxcut_35_20k_2k_8192``), ``kitti`` (``kitti_rm_ground``).

Validation pairs are every 10th item of the *training* split, held out from training, so that
nothing is ever tuned on a test split. ModelNet-style sets follow the paper's unseen-category
protocol: train on labels 0-19, test on labels 20-39.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from pathlib import Path

from torch.utils.data import Dataset, Subset

__all__ = [
    "DATASETS",
    "splits",
    "ensure_embedded",
    "embedded_folder",
    "generate_once",
    "generate_embedded",
    "mark_complete",
    "EMBEDDED_SIZES",
]

#: name -> (kind, folder under root, embedded?)
DATASETS = {
    "synthshapes40": ("modelnet", "synthshapes40", True),
    "modelnet40": ("modelnet", "modelnet40_ply_hdf5_2048", False),
    # The same shapes in users' poses (metareg.data.posed): what the register tool trains on.
    "synthshapes40_posed": ("posed", "synthshapes40", True),
    "modelnet40_posed": ("posed", "modelnet40_ply_hdf5_2048", False),
    "flyingshapes3d": ("flyingthings", "flyingshapes3d", True),
    "flyingthings3d": ("flyingthings", "data_processed_maxcut_35_20k_2k_8192", False),
    # The KITTI-like scans in two constructions (metareg.data.kittilike): frame 2 = frame 1's
    # points moved by the flow (as FlowNet3D's KITTI files are built; what Table 5 reads), or a
    # second lidar sweep sharing no point with frame 1 (harder than the paper's data).
    "kittilike": ("kitti", "kittilike_flow", True),
    "kittilike_sweeps": ("kitti", "kittilike_sweeps", True),
    "kitti": ("kitti", "kitti_rm_ground", False),
}

#: Default sizes of the embedded sets (per category for synthshapes40, scenes otherwise).
EMBEDDED_SIZES = {
    "synthshapes40": (100, 25),
    "flyingshapes3d": (200, 50),
    "kittilike": (0, 50),
    "kittilike_sweeps": (0, 50),
}

#: The construction of frame 2 (metareg.data.kittilike.CONSTRUCTIONS) of each KITTI-like set.
KITTILIKE_CONSTRUCTION = {"kittilike": "flow", "kittilike_sweeps": "sweeps"}

VAL_EVERY = 10


def _folder(name: str, root: str | os.PathLike) -> Path:
    if name not in DATASETS:
        raise ValueError(f"Unknown dataset '{name}'; expected one of {', '.join(DATASETS)}.")
    return Path(root) / DATASETS[name][1]


def embedded_folder(
    name: str, root: str | os.PathLike, sizes: tuple[int, int] | None = None, seed: int = 0
) -> Path:
    """The folder of the embedded set ``name`` of ``sizes`` (train, test) under ``root``.

    ``root/<folder>`` (the folder :data:`DATASETS` names) holds the set of its default sizes
    (:data:`EMBEDDED_SIZES`; also where ``sizes=None`` looks, whatever it holds); a set of other
    sizes has a folder of its own,
    ``root/<folder>_<train>x<test>``, so that one data root serves every preset: the tiny preset's
    10 scenes, the quick preset's 200 and a 2000-scene set lie side by side instead of one being
    refused where another is. A default folder holding exactly the sizes asked for (one made by
    hand, or by earlier versions) is used as it is. A generator seed other than the commands' 0
    adds ``_seed<N>`` (``data_scripts/generate_synthetic.py --seed``): such a set never takes the
    place of the one the commands read.
    """
    folder = _folder(name, root)
    default = sizes is None or tuple(sizes) == EMBEDDED_SIZES.get(name.replace("_posed", ""))
    if seed:
        sized = folder.name if default else f"{folder.name}_{sizes[0]}x{sizes[1]}"
        return folder.with_name(f"{sized}_seed{seed}")
    if default or _marker(folder) == (*sizes, 0):
        return folder
    return folder.with_name(f"{folder.name}_{sizes[0]}x{sizes[1]}")


#: The file whose presence says an embedded set was generated completely (its text: the sizes and
#: the generator's seed; markers written before the seed was recorded hold the sizes alone, seed 0).
MARKER = ".complete"


def mark_complete(folder: str | os.PathLike, n_train: int, n_test: int, seed: int = 0) -> None:
    """Record that ``folder`` holds a completely generated embedded set of ``n_train`` /
    ``n_test`` items drawn with generator ``seed``, so that :func:`ensure_embedded` uses it
    instead of generating it again."""
    (Path(folder) / MARKER).write_text(f"{n_train} {n_test} {seed}\n")


def generate_embedded(name: str, folder: str | os.PathLike, n_train: int, n_test: int, **kw) -> Path:
    """Generate the embedded set ``name`` (n_train / n_test items; ``kw``: the generator's seed and
    workers) in place of ``folder``, marked complete.

    It is written to ``<folder>.partial`` and replaces ``folder`` only once complete: a set there
    before stays whole and usable until then, and an interrupted run leaves no folder that looks
    complete, nor old files of a larger set beside the new ones.
    """
    from . import generate_flyingshapes3d, generate_kittilike, generate_synthshapes40

    generate = {
        "synthshapes40": generate_synthshapes40,
        "flyingshapes3d": generate_flyingshapes3d,
        "kittilike": generate_kittilike,
        "kittilike_sweeps": generate_kittilike,
    }[name]
    if name in KITTILIKE_CONSTRUCTION:
        kw = {**kw, "construction": KITTILIKE_CONSTRUCTION[name]}
    folder = Path(folder)
    part = folder.with_name(folder.name + ".partial")
    shutil.rmtree(part, ignore_errors=True)  # what an interrupted run left
    generate(part, n_train, n_test, **kw)
    mark_complete(part, n_train, n_test, kw.get("seed", 0))
    shutil.rmtree(folder, ignore_errors=True)
    os.rename(part, folder)
    return folder


@contextlib.contextmanager
def _generation_lock(folder: Path):
    """Held while a set is generated: two processes started at once (two trainings side by side)
    would otherwise both generate it, writing the same files at the same time."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # no POSIX locks (Windows): one process at a time is up to the user
        yield
        return
    with open(folder.parent / f".{folder.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _marker(folder: Path) -> tuple[int, ...] | None:
    """(train, test, seed) of the complete set in ``folder`` (None: none there)."""
    marker = folder / MARKER
    if not marker.exists():
        return None
    text = marker.read_text()
    words = text.split()
    if len(words) not in (2, 3) or not all(w.isdigit() for w in words):
        raise ValueError(
            f"{marker} should hold '<train> <test> [<seed>]' (whole numbers), not {text.strip()!r}: "
            f"delete the folder to have it generated again."
        )
    numbers = tuple(int(w) for w in words)
    return numbers if len(numbers) == 3 else numbers + (0,)


def _check_sizes(folder: Path, name: str, sizes: tuple[int, int] | None) -> Path:
    """``folder`` if the set generated there has the ``sizes`` asked for (None: any sizes) and the
    commands' seed 0 (any seed when no sizes are asked for: the ``train`` and ``evaluate``
    commands read whatever set the folder holds)."""
    *held, seed = _marker(folder)  # read once: another process may replace the folder meanwhile
    held = tuple(held)
    if sizes is not None and seed != 0:
        # e.g. a set generated with --seed 1 and moved here by hand: other scenes than the ones
        # every reported number was measured on
        raise ValueError(
            f"{folder} holds an embedded {name} set generated with seed {seed}, but reproductions "
            f"read seed 0's sets only: move it away, or delete the folder to have it generated again."
        )
    if sizes is not None and held != tuple(sizes):
        # e.g. a set generated with other sizes into the default folder by hand: used silently,
        # a run would train and report on a set of another size
        raise ValueError(
            f"{folder} holds an embedded {name} set of {held[0]} training / {held[1]} test items, "
            f"but {sizes[0]} / {sizes[1]} were asked for: use another data root, or delete the "
            f"folder to have it generated again."
        )
    return folder


def ensure_embedded(
    name: str, root: str | os.PathLike = "data", sizes: tuple[int, int] | None = None
) -> Path:
    """The folder of an embedded dataset, generating it first if it is not there yet.

    ``sizes`` (train, test) are the sizes to generate (None: :data:`EMBEDDED_SIZES`), in the folder
    :func:`embedded_folder` gives; a set already there with other sizes (made by hand) is refused
    (ValueError) when sizes are given, used when they are not.
    """
    folder = _folder(name, root)  # (refuses an unknown name)
    kind, _, embedded = DATASETS[name]
    if embedded:
        folder = embedded_folder(name, root, sizes)
    if kind == "posed":
        kind = "modelnet"
        name = name.replace("_posed", "")
    if not embedded:
        if not folder.is_dir():
            script = {"modelnet": "download_modelnet40", "flyingthings": "download_flyingthings3d"}.get(
                kind, "download_kitti"
            )
            raise FileNotFoundError(
                f"{folder} does not exist: get {name} with `python data_scripts/{script}.py --root {root}`, "
                f"or use its embedded stand-in."
            )
        return folder
    return generate_once(name, folder, sizes)


def generate_once(name: str, folder: Path, sizes: tuple[int, int] | None = None) -> Path:
    """``folder`` holding the embedded set ``name`` of ``sizes`` (None: :data:`EMBEDDED_SIZES`),
    generated there unless it is complete already (then checked with :func:`_check_sizes`); one
    process generates while others started at once wait for it."""
    if (folder / MARKER).exists():
        return _check_sizes(folder, name, sizes)
    n_train, n_test = sizes or EMBEDDED_SIZES[name]
    with _generation_lock(folder):
        # another process may have generated it while this one waited for the lock
        if (folder / MARKER).exists():
            return _check_sizes(folder, name, sizes)
        print(f"generating the embedded {name} dataset into {folder} (once) ...", flush=True)
        generate_embedded(name, folder, n_train, n_test)
    return folder


def _scene_test_folder(name: str, root: str | os.PathLike, sizes: tuple[int, int]) -> Path:
    """A folder holding the test scenes of the embedded scene set ``name`` of ``sizes``: the
    whole set's if it is there, else a set of those test scenes alone (sizes (0, n_test)),
    generated if need be. Scene i of a split depends only on (seed, split, i), so both hold the
    same test scenes; evaluating on the 50 test scenes of the 2000-scene set then takes seconds
    to generate, not the whole set's 11 minutes and 1 GB."""
    whole = embedded_folder(name, root, sizes)
    if (whole / MARKER).exists():
        return _check_sizes(whole, name, sizes)
    alone = (0, sizes[1])
    return generate_once(name, embedded_folder(name, root, alone), alone)


def _hold_out(train: Dataset) -> tuple[Subset, Subset]:
    idx = list(range(len(train)))
    val = [i for i in idx if i % VAL_EVERY == VAL_EVERY - 1]
    rest = [i for i in idx if i % VAL_EVERY != VAL_EVERY - 1]
    return Subset(train, rest), Subset(train, val)


def splits(
    name: str,
    root: str | os.PathLike = "data",
    noise: str | None = None,
    num_points: int = 2048,
    seed: int = 0,
    sizes: tuple[int, int] | None = None,
    test_only: bool = False,
) -> tuple[Dataset | None, Dataset | None, Dataset]:
    """(train, validation, test) datasets of a named set.

    Args:
        noise: 'gd', 'di' or 'po' (ModelNet-style sets only; applied to the test pairs; the
            posed sets train on a mixture of all three and test on the one given, else clean).
        num_points: points per frame the scene-flow loaders sample (FlyingThings3D: random for
            training, the first ``num_points`` for testing; KITTI: 16384 in the paper).
        test_only: only the test split is wanted (an evaluation): of an embedded scene set of
            given ``sizes`` that is not there yet only the test scenes are generated
            (:func:`_scene_test_folder`), and train and validation are None.
    Returns:
        For KITTI-style sets, which are evaluation-only, train and validation are None.
    """
    kind = DATASETS[name][0] if name in DATASETS else None
    if noise and kind in ("flyingthings", "kitti"):
        raise ValueError(f"--noise applies to ModelNet-style pairs, not to {name}.")
    test_alone = test_only and kind == "flyingthings" and DATASETS[name][2] and sizes is not None
    folder = _scene_test_folder(name, root, sizes) if test_alone else ensure_embedded(name, root, sizes)
    if kind == "modelnet":
        from . import modelnet40_pairs

        train, test = modelnet40_pairs(folder, setting="unseen", noise=None, seed=seed)
        if noise:
            _, test = modelnet40_pairs(folder, setting="unseen", noise=noise, seed=seed)
        return (*_hold_out(train), test)
    if kind == "posed":
        from . import SEEN_LABELS, UNSEEN_LABELS, ModelNet40H5
        from .posed import PosedPairs

        train = PosedPairs(ModelNet40H5(folder, "train", categories=SEEN_LABELS), train=True, seed=seed)
        test_clouds = ModelNet40H5(folder, "test", categories=UNSEEN_LABELS)
        test = PosedPairs(test_clouds, train=False, seed=seed, noise=noise or "clean")
        return (*_hold_out(train), test)
    if kind == "flyingthings":
        from . import FlyingThings3DNpz

        test = FlyingThings3DNpz(folder, "test", num_points=num_points, seed=seed)
        if test_alone:  # the folder may hold no training scenes
            return None, None, test
        train = FlyingThings3DNpz(folder, "train", num_points=num_points, seed=seed)
        return (*_hold_out(train), test)
    from . import KITTISceneFlowNpz

    test_dir = folder / "test" if (folder / "test").is_dir() else folder
    return None, None, KITTISceneFlowNpz(test_dir, num_points=num_points, seed=seed)
