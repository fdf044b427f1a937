"""Train or fine-tune the open WHAM on a studio's own BVH library (``python -m wham_blender train``).

The folder is searched recursively for ``.bvh`` files; each is retargeted onto the default
skeleton by ``retarget.load_cmu_motion`` (the CMU/iClone joint names, or any names a JSON name
map turns into them). A held-out split never trains: the clips of ``retarget.HELD_OUT_SUBJECTS`` when
the library has them (the CMU corpus: subject 007), otherwise every ``1 / held_out`` th clip in name order
(at least one clip when there are two or more). At the end the accuracy table of the
held-out clips is printed (synthetic renders as ``bench/accuracy.py`` builds them): the trained
model and, for comparison, the model it started from.
"""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from ..errors import InputError, MissingAssetError
from ..io.jsonfile import read_json
from . import retarget
from .trainer import TRAIN_FPS, TrainConfig, checkpoint_path, evaluate_open, fit

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "models" / "open_wham_library.json"
SHIPPED_WEIGHTS = Path(__file__).resolve().parents[1] / "models" / "open_wham.pt"


def find_bvh(folder: str | Path) -> list[Path]:
    """Every .bvh file under ``folder`` (recursive, sorted); one-line errors for a missing folder or none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MissingAssetError(f"BVH folder not found: {folder}")
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file())
    if not paths:
        raise InputError(f"no .bvh files under {folder}")
    stems = [p.stem for p in paths]
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise InputError(f"BVH file names must be unique (they name the clips): {', '.join(dup[:5])} appear twice")
    return paths


def split_library(paths: list[Path], held_out: float = 0.1) -> tuple[list[Path], list[Path]]:
    """(training, held-out) paths: retarget.HELD_OUT's stems where present, else every k-th clip."""
    if not 0.0 <= held_out < 1.0:
        raise InputError(f"--held-out must be a fraction in [0, 1), got {held_out}")
    known = [p for p in paths if retarget.is_held_out_subject(p)]
    if known and len(known) < len(paths):   # the CMU corpus: subject 007 stays held out
        return [p for p in paths if not retarget.is_held_out_subject(p)], known
    if held_out == 0.0 or len(paths) < 2:
        return list(paths), []
    k = max(2, int(round(1.0 / held_out)))
    test = [p for i, p in enumerate(paths) if i % k == k - 1] or [paths[-1]]
    return [p for p in paths if p not in test], test


def load_name_map(path: str | Path | None) -> dict | None:
    if not path:
        return None
    path = Path(path)
    data = read_json(path, "name map")
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise InputError(f"name map {path} must be one JSON object {{\"name in the file\": \"CMU name\"}}")
    return data


def load_clips(paths: list[Path], fps: float, name_map: dict | None = None) -> list:
    out = []
    for p in paths:
        try:
            out.append(retarget.load_cmu_motion(p, fps=fps, name_map=name_map))
        except (InputError, MissingAssetError) as exc:
            raise InputError(f"cannot use {p.name}: {exc}") from exc
    return out


def library_hash(paths: list[Path]) -> str:
    import hashlib

    digest = hashlib.sha256()
    for p in sorted(paths, key=lambda p: p.stem):
        digest.update(p.stem.encode())
        digest.update(p.read_bytes())
    return digest.hexdigest()


def accuracy_table(rows: dict[str, dict]) -> str:
    """Markdown table of pooled metrics per model."""
    from .metrics import METRIC_NAMES, METRIC_UNITS

    lines = ["| model | " + " | ".join(f"{n} ({METRIC_UNITS[n]})" for n in METRIC_NAMES) + " |",
             "|" + "---|" * (len(METRIC_NAMES) + 1)]
    for label, row in rows.items():
        lines.append(f"| {label} | " + " | ".join(f"{row[n]:.1f}" for n in METRIC_NAMES) + " |")
    return "\n".join(lines)


def train_library(bvh_dir, output, init=None, config=None, steps=None, batch=None, seed=0, device="auto",
                  threads=1, resume=False, held_out=0.1, name_map=None, progress=None, log=print,
                  stop_after=None) -> dict:
    """The ``train`` command: returns the metadata written next to ``output`` (MODEL.json), with
    ``accuracy`` (the held-out table's numbers)."""
    output = Path(output)
    if output.suffix != ".pt":
        raise InputError(f"the output must be a .pt file (MODEL.pt; MODEL.json is written next to it), got {output}")
    if init is not None and not Path(init).is_file():
        raise MissingAssetError(f"--init weights not found: {init}")
    cfg = TrainConfig.load(config if config else DEFAULT_CONFIG)
    changes = {k: v for k, v in (("steps", steps), ("batch", batch)) if v is not None}
    if changes:
        cfg = TrainConfig(**{**asdict(cfg), **changes, "save_every": min(cfg.save_every, changes.get("steps", cfg.steps))})
    if cfg.steps < 1 or cfg.batch < 1:
        raise InputError("steps and batch must be at least 1")
    nmap = load_name_map(name_map)
    paths = find_bvh(bvh_dir)
    train_paths, test_paths = split_library(paths, held_out)
    if not train_paths:
        raise InputError(f"every clip under {bvh_dir} is held out; nothing left to train on")
    log(f"{len(train_paths)} training clip(s), {len(test_paths)} held out: {', '.join(p.stem for p in test_paths) or '-'}")
    motions = load_clips(train_paths, TRAIN_FPS, nmap)
    test_motions = load_clips(test_paths, 30.0, nmap)
    if resume and not checkpoint_path(output).is_file():
        raise MissingAssetError(f"nothing to resume: no checkpoint {checkpoint_path(output)}")
    meta = fit(motions, cfg, output, seed=seed, device=device, threads=threads, log=log,
               data_hash_value=library_hash(train_paths), init=init, resume=resume, progress=progress,
               held_out_names=[p.stem for p in test_paths], stop_after=stop_after)
    if test_motions:
        from .synthetic import benchmark_sequence

        seqs = [benchmark_sequence(m, 0) for m in test_motions]
        rows = {f"trained ({output.name})": evaluate_open(output, seqs)}
        start = init if init is not None else (SHIPPED_WEIGHTS if SHIPPED_WEIGHTS.is_file() else None)
        if start is not None:
            rows[f"start ({Path(start).name})"] = evaluate_open(start, seqs)
        meta["accuracy"] = {"clips": [s["name"] for s in seqs], "camera": "true angular velocity", "seed": 0,
                            "rows": {k: {n: round(v, 2) for n, v in r.items()} for k, r in rows.items()}}
        output.with_suffix(".json").write_text(json.dumps(meta, indent=1))
        log(f"\nheld-out accuracy ({len(seqs)} clip(s), synthetic renders, true camera):\n" + accuracy_table(rows))
    else:
        log("no held-out clips: no accuracy table (use --held-out with two or more clips)")
    return meta
