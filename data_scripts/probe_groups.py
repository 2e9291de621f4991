"""The probes of ``data_scripts/probe_inputs.py``, one function per area; each returns its :class:`Probe` list.

A group is called after the groups before it have run, so it may use what they made (the humans folder, the
reference training run, the benchmark). Every command runs on tiny inputs with the quick preset and a few
training / fit steps (:data:`FAST_FIT`, :func:`train_args`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import pickle
import shutil
import signal
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from probe_files import FORMATS, loader_cases, off_bytes, ply_ascii_bytes, xyz_bytes
from probe_harness import (Outcome, Probe, error_or_valid, fork_run, one_line_error, run_api, run_cli,
                           run_subprocess, valid)

NOBODY = 65534
# a fit of a few steps: the probes test the plumbing, not the map's quality
FAST_FIT = ["--set", "infer.stage1_steps=4", "--set", "infer.stage2_steps=4", "--set", "infer.n_restarts=1",
            "--set", "infer.n_points=256", "--set", "infer.retrieval_points=64", "--set",
            "infer.max_target_points=400", "--set", "infer.init=mean"]


@dataclass
class Context:
    work: Path
    rng: np.random.Generator
    seed: int
    files: dict = field(default_factory=dict)
    ref_seconds: float = 0.0
    reuse: bool = False  # --work: keep the setup's outputs between runs


def has_checkpoint_module() -> bool:
    return importlib.util.find_spec("ifmatch.checkpoint") is not None


def run_probe(p: Probe, ctx: Context) -> None:
    if p.needs == "checkpoint" and not has_checkpoint_module():
        p.status, p.got = "PENDING", ("needs branch checkpoint (ifmatch/checkpoint.py: format 2, --device parsing, "
                                      "the divergence stop, Matcher's strict overrides), not in this checkout")
        return
    t0 = time.perf_counter()
    try:
        ok, got = p.check()
    except Exception as exc:  # a bug of the probe itself, or a precondition that an earlier probe left unmet
        ok, got = False, f"probe could not run: {type(exc).__name__}: {str(exc)[:200]}"
    p.seconds = time.perf_counter() - t0
    p.status, p.got = ("PASS" if ok else "FAIL"), got


def err(cmd, must=None, **kw):
    """A check: the command (CLI argv, or a callable for the API) ends in one line (matching ``must``)."""
    return lambda: one_line_error(_go(cmd, **kw), must)


def _go(cmd, ctx=None, **kw) -> Outcome:
    work = kw.pop("work")
    return run_api(cmd, work, **kw) if callable(cmd) else run_cli(cmd, work, **kw)


def train_args(ctx: Context, out: Path, *extra: str, steps: int = 20) -> list[str]:
    return ["train", "--preset", "quick", "--data", ctx.files["humans"], "--out", out, "--workers", "1",
            "--no-progress", "--set", "train.max_minutes=none", "--set", "train.batch_size=2", "--set",
            f"train.max_steps={steps}", "--set", "train.checkpoint_every=4", "--set", "train.log_every=1", *extra]


def match_args(ctx: Context, *extra: str, out=None, ckpt=True) -> list[str]:
    out = out or ctx.work / "map.txt"
    c = ["--checkpoint", ctx.files["ref_ckpt"]] if ckpt else []
    return ["match", ctx.files["src"], ctx.files["tgt"], "--out", out, *c, *FAST_FIT, *extra]


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _tree_digest(folder: Path, skip: tuple[str, ...] = ()) -> dict:
    return {str(p.relative_to(folder)): _sha(p) for p in sorted(Path(folder).rglob("*"))
            if p.is_file() and not any(s in str(p) for s in skip)}


# ----------------------------------------------------------------------------------------------------------
def setup_probes(ctx: Context) -> list[Probe]:
    w = ctx.work
    H = w / "humans"
    ctx.files["humans"] = H

    def humans():
        if ctx.reuse and (H / "split.json").exists():
            o = Outcome(0, "", "", 0.0)
        else:
            o = run_cli(["data", "humans", "--out", H, "--n-train", "3", "--n-test", "3", "--seed", str(ctx.seed),
                        "--topology", "notoes_collapse10pc", "--no-progress"], w, timeout=900)
        if o.rc == 0:
            split = json.loads((H / "split.json").read_text())
            ctx.files["src"] = H / "meshes" / f"{split['test'][0]}.ply"
            ctx.files["tgt"] = H / "meshes" / f"{split['test'][1]}.ply"
        return valid(o, lambda o: (len(list((H / "meshes").glob("*.ply"))) == 6,
                                   f"exit 0: {len(list((H / 'meshes').glob('*.ply')))} meshes"))

    def reference():
        ctx.files["ref_ckpt"] = w / "runs" / "ref" / "last.pt"
        if ctx.reuse and ctx.files["ref_ckpt"].exists():
            ctx.ref_seconds = json.loads((w / "ref_seconds.json").read_text())
            return True, "reused (--work)"
        t0 = time.perf_counter()
        o = run_cli(train_args(ctx, w / "runs" / "ref"), w, timeout=900)
        ctx.ref_seconds = time.perf_counter() - t0
        (w / "ref_seconds.json").write_text(json.dumps(ctx.ref_seconds))
        return valid(o, lambda o: (ctx.files["ref_ckpt"].is_file(), f"exit 0: last.pt after 20 steps in {o.seconds:.0f} s"))

    def variants():
        ctx.files["bench"] = w / "bench"
        if ctx.reuse and (w / "bench" / "variants.json").exists():
            return True, "reused (--work)"
        o = run_cli(["data", "variants", "--data", H, "--out", w / "bench", "--variants", "noisy_cloud", "--seed", "0"],
                    w, timeout=600)
        ctx.files["bench"] = w / "bench"
        return valid(o, lambda o: ((w / "bench" / "variants.json").is_file(), "exit 0: variants.json written"))

    return [
        Probe("S1", "setup", "data humans --n-train 3 --n-test 3 --seed S (coarse topology)", "exit 0, 6 meshes", humans),
        Probe("S2", "setup", "train --preset quick, 20 steps, checkpoint every 4 (the reference run)",
              "exit 0, last.pt", reference),
        Probe("S3", "setup", "data variants --variants noisy_cloud", "exit 0, variants.json", variants),
    ]


# ----------------------------------------------------------------------------------------------------------
def _describe_shape(path: Path) -> str:
    from ifmatch.data.io import load_shape

    s = load_shape(path)
    v = s.vertices
    assert v.ndim == 2 and v.shape[1] == 3 and len(v) > 0, f"vertices of shape {v.shape}"
    assert np.isfinite(v).all(), "non-finite vertices returned"
    nf = 0
    if s.faces is not None:
        assert s.faces.min() >= 0 and s.faces.max() < len(v), "face index out of range returned"
        nf = len(s.faces)
    return f"loaded: {len(v)} vertices, {nf} faces"


def _arrays(ctx: Context) -> tuple[np.ndarray, np.ndarray]:
    """The source test body's vertices and faces: the mesh every loader file is written from."""
    if "arrays" not in ctx.files:
        from ifmatch.data.io import load_mesh

        good = load_mesh(ctx.files["src"])
        ctx.files["arrays"] = (good.vertices.astype(np.float64), good.faces.astype(np.int64))
    return ctx.files["arrays"]


def loader_probes(ctx: Context) -> list[Probe]:
    v, f = _arrays(ctx)
    probes = []
    for fmt in FORMATS:
        d = ctx.work / "files" / fmt.name
        d.mkdir(parents=True, exist_ok=True)
        (d / f"good{fmt.suffix}").write_bytes(fmt.write(v, f))
        other = off_bytes(v, f) if fmt.suffix == ".ply" else (xyz_bytes(v) if fmt.name == "npy" else ply_ascii_bytes(v, f))
        for k, (what, expect, content) in enumerate(loader_cases(fmt, v, f, ctx.rng, other)):
            path = d / f"case{k:02d}{fmt.suffix}"
            uid = None
            if content == "<dir>":
                path.mkdir()
            elif content == "<unreadable>":
                path.write_bytes(fmt.write(v, f))
                path.chmod(0)
                uid = NOBODY
            else:
                path.write_bytes(content)

            def check(path=path, expect=expect, uid=uid):
                o = run_api(lambda: _describe_shape(path), ctx.work, uid=uid, timeout=120)
                return one_line_error(o) if expect == "error" else error_or_valid(o)

            probes.append(Probe(f"L-{fmt.name}-{k:02d}", f"loader {fmt.name}", f"load_shape: {what}",
                                "one-line error" if expect == "error" else "one-line error or a valid shape",
                                check))
    # the good files themselves load (so the errors above are the damage, not the writer)
    for fmt in FORMATS:
        path = ctx.work / "files" / fmt.name / f"good{fmt.suffix}"
        probes.append(Probe(f"L-{fmt.name}-ok", f"loader {fmt.name}", "load_shape: the undamaged file",
                            f"loads {len(v)} points" + (" and faces" if fmt.mesh else ""),
                            lambda path=path: valid(run_api(lambda: _describe_shape(path), ctx.work, timeout=120))))
    return probes


def loader_cli_probes(ctx: Context) -> list[Probe]:
    w, (v, f) = ctx.work, _arrays(ctx)
    d = w / "files" / "cli"
    d.mkdir(parents=True, exist_ok=True)
    off = off_bytes(v, f)
    lines = off.decode().splitlines(keepends=True)
    cut_faces = "".join(lines[: 2 + len(v) + len(f) // 2]).encode()  # cut at a line boundary in the face section
    ply = ply_ascii_bytes(v, f).decode()
    head, body = ply.split("end_header\n")
    rows = body.splitlines(keepends=True)
    ply700 = (head + "end_header\n" + "".join(rows[:700])).encode()  # 700 of the vertex rows, no faces
    obj0 = ("\n".join(f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v) + "\n" +
            "\n".join(f"f {a} {b + 1} {c + 1}" for a, b, c in f) + "\n").encode()  # the first index of each face 0-based
    files = {"empty.off": b"", "cut_faces.off": cut_faces, "rows700.ply": ply700, "index0.obj": obj0,
             "mesh.txt": off}
    for name, data in files.items():
        (d / name).write_bytes(data)
    (d / "folder.ply").mkdir(exist_ok=True)
    pre = lambda p: ["preprocess", p, "--out", w / "pre_out", "--n-surface", "64", "--n-volume", "64",  # noqa: E731
                     "--workers", "1", "--quiet"]
    tgt = ctx.files["tgt"]
    m = lambda p: ["match", p, tgt, "--out", w / "m.txt", *FAST_FIT]  # noqa: E731
    cases = [
        ("preprocess: zero-byte OFF", pre(d / "empty.off"), "empty"),
        ("preprocess: OFF cut at a line boundary in its face section", pre(d / "cut_faces.off"), r"face|truncat|expect|fewer|end"),
        ("preprocess: ASCII PLY with 700 of its vertex rows", pre(d / "rows700.ply"), r"truncat|expect|fewer|end|rows"),
        ("preprocess: OBJ with index 0 (OBJ is 1-based)", pre(d / "index0.obj"), r"\b0\b|1-based|one-based"),
        ("preprocess: a folder named x.ply", pre(d / "folder.ply"), r"director|folder|no mesh|not a file"),
        ("preprocess: a file that does not exist", pre(d / "nope.off"), r"not found|no such|does not exist|missing"),
        ("match: zero-byte OFF as source", m(d / "empty.off"), "empty"),
        ("match: OFF cut in its face section as source", m(d / "cut_faces.off"), r"face|truncat|expect|fewer|end"),
        ("match: an OFF mesh named .txt as source", m(d / "mesh.txt"), r"format|suffix"),
        ("match: a folder as target", ["match", ctx.files["src"], d, "--out", w / "m.txt"], r"director|folder|not a file"),
    ]
    return [Probe(f"LC{k:02d}", "loader CLI", " ".join(map(str, a[:2])).replace(str(w), "TMP") + f" ({what})",
                  "exit 2, one line" + (f" saying /{must}/" if must else ""),
                  err(a, must, work=w, timeout=300)) for k, (what, a, must) in enumerate(cases)]


# ----------------------------------------------------------------------------------------------------------
def config_probes(ctx: Context) -> list[Probe]:
    w = ctx.work
    t = lambda *s: train_args(ctx, w / "runs" / "cfg", *s)  # noqa: E731
    bad_sets = [
        ("loss.nosuch=1", r"nosuch|unknown"), ("nosuch.lr=1", r"nosuch|unknown|section"), ("loss.surf", r"="),
        ("train.batch_size=abc", r"batch_size"), ("train.batch_size=-1", r"batch_size"),
        ("train.batch_size=1.5", r"batch_size"), ("infer.use_sdr=maybe", r"use_sdr"),
        ("infer.init=bogus", r"init"), ("infer.chamfer_trim=1.5", r"chamfer_trim"), ("loss.surf=", r"surf"),
        ("train.lr=nan", r"lr"), ("model.latent_dim=0", r"latent_dim"),
    ]
    probes = [Probe(f"C{k:02d}", "config", f"train --set {s}", f"exit 2, one line naming /{must}/",
                    err(t("--set", s), must, work=w, timeout=300)) for k, (s, must) in enumerate(bad_sets)]
    probes += [
        Probe("C20", "config", "train --preset nosuch", "exit 2, one line", err(
            ["train", "--preset", "nosuch", "--data", ctx.files["humans"], "--out", w / "runs" / "cfg"], r"preset",
            work=w)),
        Probe("C21", "config", "train --loss-weights nosuch", "exit 2, one line", err(
            t("--loss-weights", "nosuch"), r"loss-weights|choice", work=w)),
        Probe("C22", "config", "match --set train.lr=1 (a training setting at test time)", "exit 2, one line",
              err(match_args(ctx, "--set", "train.lr=1"), r"train\.lr|infer", work=w, timeout=300), needs="checkpoint"),
        Probe("C23", "config", "match --set infer.nosuch=1", "exit 2, one line",
              err(match_args(ctx, "--set", "infer.nosuch=1"), r"nosuch", work=w, timeout=300)),
        Probe("C24", "config", "evaluate --set train.lr=1", "exit 2, one line", err(
            ["evaluate", "--benchmark", ctx.files["bench"], "--out", w / "ev_cfg", "--checkpoint", ctx.files["ref_ckpt"],
             "--set", "train.lr=1", "--no-progress"], r"train\.lr|infer", work=w, timeout=300), needs="checkpoint"),
        Probe("C25", "config", "data variants --set nosuch.fraction=1", "exit 2, one line", err(
            ["data", "variants", "--data", ctx.files["humans"], "--out", w / "var_cfg", "--set", "nosuch.fraction=1"],
            r"nosuch", work=w)),
        Probe("C26", "config", "data variants --set clutter.nosuch=1", "exit 2, one line", err(
            ["data", "variants", "--data", ctx.files["humans"], "--out", w / "var_cfg", "--variants", "clutter",
             "--set", "clutter.nosuch=1"], r"nosuch", work=w)),
        Probe("C27", "config", "data variants --set clutter.fraction=-1", "exit 2, one line", err(
            ["data", "variants", "--data", ctx.files["humans"], "--out", w / "var_cfg", "--variants", "clutter",
             "--set", "clutter.fraction=-1"], r"fraction", work=w, timeout=300)),
    ]
    return probes


# ----------------------------------------------------------------------------------------------------------
def item6_probes(ctx: Context) -> list[Probe]:
    """The eleven tracebacks of issue 15 item 6 (the NaN checkpoint is K-nan, IFMATCH_MODE is M01)."""
    w, H = ctx.work, ctx.files["humans"]
    good_off = w / "files" / "good6.off"
    good_off.parent.mkdir(parents=True, exist_ok=True)
    good_off.write_bytes(off_bytes(*_arrays(ctx)))
    pre = lambda *s: ["preprocess", good_off, "--out", w / "pre6", "--workers", "1", "--quiet", *s]  # noqa: E731

    def diverging():
        out = w / "runs" / "diverge"
        o = run_cli(train_args(ctx, out, "--set", "train.lr=1e30", "--set", "train.lr_latent=1e30", steps=20), w,
                    timeout=600)
        ok, got = one_line_error(o, r"diverg|nan|inf|finite")
        if ok and (out / "last.pt").exists():
            import torch

            state = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
            if any(not bool(torch.isfinite(t).all()) for t in state["model"].values() if t.is_floating_point()):
                return False, got + " [but last.pt holds NaN weights]"
        return ok, got

    def bench():
        from ifmatch.studies.bench import main

        return fork_run(lambda: main(["train", "--preset", "nosuch"]), w, timeout=300)

    return [
        Probe("T01", "item 6", "match SRC TGT --seed -1", "exit 2, one line", err(
            match_args(ctx, "--seed", "-1"), r"seed", work=w, timeout=300)),
        Probe("T02", "item 6", "preprocess MESH --seed -1", "exit 2, one line", err(pre("--seed", "-1"), r"seed", work=w)),
        Probe("T03", "item 6", "preprocess MESH --n-surface 1e10", "exit 2, one line", err(
            pre("--n-surface", "1e10"), r"n-surface|surface", work=w, timeout=300)),
        Probe("T04", "item 6", "data variants --set clutter.fraction=abc", "exit 2, one line", err(
            ["data", "variants", "--data", H, "--out", w / "var6", "--variants", "clutter", "--set",
             "clutter.fraction=abc"], r"fraction", work=w)),
        Probe("T05", "item 6", "train --device cuda (this torch: CPU only)", "exit 2, one line (or a run on a GPU "
              "machine)", lambda: _cuda_probe(ctx), needs="checkpoint"),
        Probe("T06", "item 6", "train --device foo", "exit 2, one line", err(
            train_args(ctx, w / "runs" / "dev", "--device", "foo"), r"device|foo", work=w), needs="checkpoint"),
        Probe("T07", "item 6", "train --set train.lr=1e30 (diverges)", "exit 2, one line naming the divergence; "
              "no NaN checkpoint", diverging, needs="checkpoint"),
        Probe("T08", "item 6", "experiments training-size --sizes abc", "exit 2, one line", err(
            ["experiments", "training-size", "--data", H, "--bench", ctx.files["bench"], "--out", w / "ts",
             "--sizes", "abc"], r"abc|sizes", work=w)),
        Probe("T09", "item 6", "python -m ifmatch.bench train --preset nosuch", "exit 2, one line",
              lambda: one_line_error(bench(), r"preset")),
    ]


def _cuda_probe(ctx: Context):
    import torch

    o = run_cli(train_args(ctx, ctx.work / "runs" / "cuda", "--device", "cuda", steps=2), ctx.work, timeout=600)
    if torch.cuda.is_available():
        return valid(o)
    return one_line_error(o, r"cuda")


# ----------------------------------------------------------------------------------------------------------
def unclear_probes(ctx: Context) -> list[Probe]:
    """Messages that must name the problem in the user's terms (issue 15 item 6, the unclear ones)."""
    w, H, (v, f) = ctx.work, ctx.files["humans"], _arrays(ctx)
    d = w / "files" / "unclear"
    d.mkdir(parents=True, exist_ok=True)
    (d / "nosplit").mkdir(exist_ok=True)
    (d / "nobench").mkdir(exist_ok=True)
    hdr = ply_ascii_bytes(v, f).replace(b"property float x", b"property float128 x", 1)
    (d / "badtype.ply").write_bytes(hdr)
    fb = f.copy()
    fb[0] = [0, 1, len(v) + 100]
    (d / "pastface.off").write_bytes(off_bytes(v, fb))
    np.save(d / "two.npy", v[:, :2].astype(np.float32))
    (d / "words.xyz").write_bytes(b"1 2 3\nfour five six\n")
    (d / "onevert.off").write_bytes(b"OFF\n1 0 0\n0 0 0\n")
    (d / "noply.ply").write_bytes(b"not a ply file at all\n")
    tgt = ctx.files["tgt"]
    m = lambda p: ["match", p, tgt, "--out", w / "m.txt", *FAST_FIT]  # noqa: E731
    cases = [
        ("train --data FOLDER without split.json", ["train", "--preset", "quick", "--data", d / "nosplit", "--out", w / "runs" / "u"], r"split\.json"),
        ("train --data a folder that does not exist", ["train", "--data", w / "nope", "--out", w / "runs" / "u"], r"nope|not found|no such|does not exist"),
        ("evaluate --benchmark FOLDER without variants.json", ["evaluate", "--benchmark", d / "nobench", "--out", w / "ev_u"], r"variants\.json"),
        ("evaluate --pairs abc", ["evaluate", "--benchmark", ctx.files["bench"], "--out", w / "ev_u", "--pairs", "abc"], r"pairs|abc"),
        ("evaluate --methods nosuch", ["evaluate", "--benchmark", ctx.files["bench"], "--out", w / "ev_u", "--methods", "nosuch"], r"nosuch|method"),
        ("match: PLY with property type float128", m(d / "badtype.ply"), r"float128|type"),
        ("match: OFF whose face indexes vertex V+100", m(d / "pastface.off"), r"face|index|vert"),
        ("match: .npy of shape (N, 2)", m(d / "two.npy"), r"shape|3|column"),
        ("match: .xyz with words for numbers", m(d / "words.xyz"), r"line|number|four|numeric"),
        ("match: OFF with a single vertex and no faces", m(d / "onevert.off"), r"vert|point|face|empty|few"),
        ("match: .ply holding plain text", m(d / "noply.ply"), r"ply|header"),
        ("data humans --n-train 0", ["data", "humans", "--out", w / "h0", "--n-train", "0"], r"n-train|>= 1|positive"),
        ("data variants --variants nosuch", ["data", "variants", "--data", H, "--out", w / "var_u", "--variants", "nosuch"], r"nosuch|variant"),
    ]
    return [Probe(f"U{k:02d}", "unclear", what, f"exit 2, one line saying /{must}/", err(a, must, work=w, timeout=300))
            for k, (what, a, must) in enumerate(cases)]


def ignored_probes(ctx: Context) -> list[Probe]:
    """Settings issue 15 found accepted and then ignored: each must be refused."""
    w = ctx.work
    t = lambda out, *s: train_args(ctx, w / "runs" / out, *s, steps=2)  # noqa: E731
    return [
        Probe("I01", "ignored", "train --limit -1", "exit 2, one line", err(t("lim1", "--limit", "-1"), r"limit", work=w)),
        Probe("I02", "ignored", "train --limit 0", "exit 2, one line", err(t("lim0", "--limit", "0"), r"limit", work=w)),
        Probe("I03", "ignored", "train --limit 1000 (the folder has 3 shapes)", "exit 2, one line, or a run on all 3",
              lambda: error_or_valid(run_cli(t("lim1000", "--limit", "1000"), w, timeout=600))),
        Probe("I04", "ignored", "match --set model.latent_dim=999", "exit 2, one line", err(
            match_args(ctx, "--set", "model.latent_dim=999"), r"latent_dim|model", work=w, timeout=300), needs="checkpoint"),
        Probe("I05", "ignored", "match --set loss.surf=0", "exit 2, one line", err(
            match_args(ctx, "--set", "loss.surf=0"), r"loss", work=w, timeout=300), needs="checkpoint"),
        Probe("I06", "ignored", "evaluate --set model.latent_dim=999", "exit 2, one line", err(
            ["evaluate", "--benchmark", ctx.files["bench"], "--out", w / "ev_i", "--checkpoint", ctx.files["ref_ckpt"],
             "--set", "model.latent_dim=999", "--no-progress"], r"latent_dim|model", work=w, timeout=300), needs="checkpoint"),
        Probe("I07", "ignored", "evaluate --set loss.surf=0", "exit 2, one line", err(
            ["evaluate", "--benchmark", ctx.files["bench"], "--out", w / "ev_i", "--checkpoint", ctx.files["ref_ckpt"],
             "--set", "loss.surf=0", "--no-progress"], r"loss", work=w, timeout=300), needs="checkpoint"),
    ]


def device_mode_probes(ctx: Context) -> list[Probe]:
    w = ctx.work
    t = lambda *s: train_args(ctx, w / "runs" / "dm", *s, steps=2)  # noqa: E731
    bad_mode_cli = lambda value: lambda: one_line_error(  # noqa: E731
        run_cli(t(), w, env={"IFMATCH_MODE": value}, timeout=300), r"IFMATCH_MODE")
    return [
        Probe("D01", "device", "train --device cuda:7", "exit 2, one line", err(t("--device", "cuda:7"), r"cuda", work=w), needs="checkpoint"),
        Probe("D02", "device", "train --device ''", "exit 2, one line", err(t("--device", ""), r"device", work=w), needs="checkpoint"),
        Probe("D03", "device", "experiments training-size --device foo", "exit 2, one line", err(
            ["experiments", "training-size", "--data", ctx.files["humans"], "--bench", ctx.files["bench"], "--out",
             w / "ts", "--device", "foo"], r"device|foo", work=w)),
        Probe("M01", "IFMATCH_MODE", "IFMATCH_MODE=quik python -m ifmatch match SRC TGT (a real process)",
              "exit 2, one line naming IFMATCH_MODE", lambda: one_line_error(
                  run_subprocess(match_args(ctx), w, env={"IFMATCH_MODE": "quik"}), r"IFMATCH_MODE")),
        Probe("M02", "IFMATCH_MODE", "IFMATCH_MODE=quik python -m ifmatch --version (a real process)",
              "exit 0, the version", lambda: valid(run_subprocess(["--version"], w, env={"IFMATCH_MODE": "quik"}),
                                                   lambda o: ("ifmatch" in o.stdout, f"exit 0: {o.stdout.strip()}"))),
        Probe("M03", "IFMATCH_MODE", "IFMATCH_MODE=fulll train", "exit 2, one line naming IFMATCH_MODE", bad_mode_cli("fulll")),
        Probe("M04", "IFMATCH_MODE", "IFMATCH_MODE=1 train", "exit 2, one line naming IFMATCH_MODE", bad_mode_cli("1")),
        Probe("M05", "IFMATCH_MODE", "IFMATCH_MODE=' QUICK ' train --data MISSING", "accepted (spaces and case): the "
              "error is about the data", lambda: one_line_error(run_cli(
                  ["train", "--data", w / "nope", "--out", w / "runs" / "m5"], w, env={"IFMATCH_MODE": " QUICK "}),
                  r"nope|not found|split")),
    ]


# ----------------------------------------------------------------------------------------------------------
def out_probes(ctx: Context) -> list[Probe]:
    """``--out`` equal to an input: refused, and the input left as it was."""
    w = ctx.work
    src, tgt = ctx.files["src"], ctx.files["tgt"]
    copy = w / "files" / "outeq"
    copy.mkdir(parents=True, exist_ok=True)
    s2, t2 = copy / "src.ply", copy / "tgt.ply"
    shutil.copy(src, s2)
    shutil.copy(tgt, t2)
    link = copy / "link.ply"
    if not link.exists():
        link.symlink_to(t2)

    def same_input(argv, must, *keep):
        def check():
            shutil.copy(src, s2)  # fresh copies: a probe that wrote over an input must not spoil the next one
            shutil.copy(tgt, t2)
            before = [_sha(p) for p in keep]
            ok, got = one_line_error(run_cli(argv, w, timeout=300), must)
            if ok and [_sha(p) for p in keep] != before:
                return False, got + " [but an input changed]"
            return ok, got
        return check

    fit = FAST_FIT + ["--checkpoint", ctx.files["ref_ckpt"]]
    bench, H = ctx.files["bench"], ctx.files["humans"]
    return [
        Probe("O01", "--out = input", "match SRC TGT --out SRC", "exit 2, one line; SRC unchanged",
              same_input(["match", s2, t2, "--out", s2, *fit], r"--out|input", s2)),
        Probe("O02", "--out = input", "match SRC TGT --out LINK (a symlink to TGT)", "exit 2, one line; TGT unchanged",
              same_input(["match", s2, t2, "--out", link, *fit], r"--out|input", t2)),
        Probe("O03", "--out = input", "match SRC TGT --out DIR/../src.ply", "exit 2, one line; SRC unchanged",
              same_input(["match", s2, t2, "--out", copy / "x" / ".." / "src.ply", *fit], r"--out|input", s2)),
        Probe("O04", "--out = input", "preprocess DIR --out DIR", "exit 2, one line",
              same_input(["preprocess", copy, "--out", copy, "--workers", "1", "--quiet"], r"--out|input", s2)),
        Probe("O05", "--out = input", "data variants --data H --out H", "exit 2, one line; H unchanged",
              same_input(["data", "variants", "--data", H, "--out", H, "--variants", "noisy_cloud"], r"--out|input",
                         H / "split.json")),
        Probe("O06", "--out = input", "evaluate --benchmark B --out B", "exit 2, one line; B unchanged",
              same_input(["evaluate", "--benchmark", bench, "--out", bench, "--checkpoint", ctx.files["ref_ckpt"],
                          "--no-progress"], r"--out|input|benchmark", bench / "variants.json")),
        Probe("O07", "--out = input", "match SRC TGT --render SRC", "exit 2, one line; SRC unchanged",
              same_input(["match", s2, t2, "--out", w / "m7.txt", "--render", s2, *fit], r"--render|input", s2)),
    ]


from probe_groups2 import (cache_probes, checkpoint_probes, concurrency_probes, determinism_probes,  # noqa: E402,F401
                           kill_probes)
