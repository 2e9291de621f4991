"""The probes of ``data_scripts/probe_inputs.py`` that need a trained model or a running process: checkpoints,
caches, kill -9 and resume, concurrency, determinism (see ``probe_groups.py`` for the others)."""

from __future__ import annotations

import builtins
import json
import os
import pickle
import shutil
import signal
import subprocess
import time
import zipfile
from pathlib import Path

import numpy as np

from probe_harness import Outcome, Probe, error_or_valid, fork_run, one_line_error, run_api, run_cli, valid

FAST_FIT = ["--set", "infer.stage1_steps=4", "--set", "infer.stage2_steps=4", "--set", "infer.n_restarts=1",
            "--set", "infer.n_points=256", "--set", "infer.retrieval_points=64", "--set",
            "infer.max_target_points=400", "--set", "infer.init=mean"]
ROOT = Path(__file__).resolve().parent.parent


def _args():
    from probe_groups import match_args, train_args

    return match_args, train_args


class Evil:
    """Unpickling it opens (creates) ``marker`` for writing: the code a malicious checkpoint runs."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return builtins.open, (self.marker, "w")


def _sha(p: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


def _weights(path: Path) -> dict:
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # a format-1 file of our own making (trusted): only to compare weights
        state = torch.load(path, map_location="cpu", weights_only=False)
    return state["model"]


def _same_weights(a: Path, b: Path) -> tuple[bool, str]:
    import torch

    wa, wb = _weights(a), _weights(b)
    if wa.keys() != wb.keys():
        return False, "different tensor names"
    diff = [k for k in wa if not torch.equal(wa[k], wb[k])]
    return not diff, (f"{len(wa)} tensors bit-identical" if not diff else f"{len(diff)} of {len(wa)} tensors differ")


# ----------------------------------------------------------------------------------------------------------
# checkpoints
# ----------------------------------------------------------------------------------------------------------
def _resave(state: dict, path: Path) -> Path:
    import torch

    from ifmatch.checkpoint import state_digest

    state["sha256"] = state_digest(state)
    torch.save(state, path)
    return path


def _flip_member(data: bytes, member: str, where: float) -> bytes:
    """Flip one byte inside a stored zip member (its data, not its header): the CRC no longer matches."""
    import io

    with zipfile.ZipFile(io.BytesIO(data)) as z:
        info = next(i for i in z.infolist() if i.filename.endswith(member))
    off = info.header_offset
    n_name, n_extra = int.from_bytes(data[off + 26: off + 28], "little"), int.from_bytes(data[off + 28: off + 30], "little")
    start = off + 30 + n_name + n_extra
    i = start + int(info.compress_size * where)
    b = bytearray(data)
    b[i] ^= 0xFF
    return bytes(b)


def _make_checkpoints(ctx) -> dict:
    """The broken checkpoints, made once from the reference run's last.pt (format 2)."""
    import torch

    if "ck" in ctx.files:
        return ctx.files["ck"]
    d = ctx.work / "ck"
    d.mkdir(exist_ok=True)
    base = Path(ctx.files["ref_ckpt"])
    good = base.read_bytes()
    marker = d / "PWNED"
    ck = {"marker": marker}
    torch.save({"format": 2, "config": {}, "payload": Evil(marker)}, d / "mal_zip.pt")
    (d / "mal_legacy.pt").write_bytes(pickle.dumps(Evil(marker), protocol=2))
    ck["mal_zip"], ck["mal_legacy"] = d / "mal_zip.pt", d / "mal_legacy.pt"
    with zipfile.ZipFile(base) as z:
        tensor_member = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size).filename
    for name, data in {
        "flip_tensor": _flip_member(good, tensor_member.split("/", 1)[1], 0.5),
        "flip_pickle": _flip_member(good, "data.pkl", 0.6),
        "flip_directory": good[:-30] + bytes([good[-30] ^ 0xFF]) + good[-29:],
        "cut10": good[: len(good) // 10], "cut50": good[: len(good) // 2], "cut_end": good[:-10],
        "empty": b"", "text": b"this is not a checkpoint\n",
    }.items():
        (d / f"{name}.pt").write_bytes(data)
        ck[name] = d / f"{name}.pt"
    (d / "folder.pt").mkdir(exist_ok=True)
    ck["folder"] = d / "folder.pt"
    torch.save(torch.zeros(3), d / "tensor.pt")
    ck["tensor"] = d / "tensor.pt"
    load = lambda: torch.load(base, map_location="cpu", weights_only=True)  # noqa: E731
    s = load()
    s["format"] = 3
    ck["format3"] = _resave(s, d / "format3.pt")
    s = load()
    k = next(k for k, v in s["model"].items() if v.is_floating_point() and v.numel() > 1)
    s["model"][k] = s["model"][k].clone()
    s["model"][k].view(-1)[0] = float("nan")
    ck["nan"] = _resave(s, d / "nan.pt")
    s = load()
    s["template"]["vertices"] = s["template"]["vertices"][:10].clone()
    ck["tpl10"] = _resave(s, d / "tpl10.pt")
    s = load()
    s["template"]["faces"] = s["template"]["faces"].clone()
    s["template"]["faces"][0, 0] = 10**6
    ck["tpl_faces"] = _resave(s, d / "tpl_faces.pt")
    s = load()
    s["n_shapes"] = s["n_shapes"] + 5
    ck["n_shapes"] = _resave(s, d / "n_shapes.pt")
    s = load()
    del s["sha256"]
    torch.save(s, d / "no_sha.pt")
    ck["no_sha"] = d / "no_sha.pt"
    # a genuine format-1 checkpoint: the shipped model before format 2 (commit 36408c4 of this repository)
    old = subprocess.run(["git", "-C", str(ROOT), "show", "36408c4:ifmatch/assets/model_cpu.pt"], capture_output=True)
    (d / "format1.pt").write_bytes(old.stdout)
    ck["format1"] = d / "format1.pt"
    ctx.files["ck"] = ck
    return ck


def checkpoint_probes(ctx) -> list[Probe]:
    match_args, train_args = _args()
    w = ctx.work

    def ck(name):
        return _make_checkpoints(ctx)[name]

    def refused(argv_of, must=None, timeout=300):
        def check():
            c = _make_checkpoints(ctx)
            c["marker"].unlink(missing_ok=True)
            o = argv_of(c)
            ok, got = one_line_error(o if isinstance(o, Outcome) else run_cli(o, w, timeout=timeout), must)
            if c["marker"].exists():
                return False, got + " [THE PICKLE RAN: marker file written]"
            return ok, got
        return check

    def m(name, must=None):
        return refused(lambda c: match_args(ctx, ckpt=False) + ["--checkpoint", c[name]], must)

    def api_read(name, must=None):
        def call():
            from ifmatch.checkpoint import read_checkpoint

            read_checkpoint(ck(name))
            return "loaded"
        return refused(lambda c: run_api(call, w, timeout=120), must)

    def same_or_refused(name):
        def call():
            import torch

            from ifmatch.checkpoint import read_checkpoint

            a, b = read_checkpoint(ctx.files["ref_ckpt"]), read_checkpoint(ck(name))
            same = a["model"].keys() == b["model"].keys() and all(torch.equal(a["model"][k], b["model"][k])
                                                                  for k in a["model"])
            if not same or a["sha256"] != b["sha256"]:
                raise AssertionError("loaded, with contents that differ from the good file")
            return "loaded: every tensor and value equal to the good file's (the flip hit no data)"
        return lambda: error_or_valid(run_api(call, w, timeout=120))

    def evaluate(option):
        return refused(lambda c: ["evaluate", "--benchmark", ctx.files["bench"], "--out", w / f"ev_mal{option}",
                                  option, c["mal_zip"], "--no-progress", *FAST_FIT] +
                       (["--methods", "surface_only", "--checkpoint", ctx.files["ref_ckpt"]]
                        if option == "--surface-only-checkpoint" else []), r"python objects|pickle|tensors")

    def resume_mal(c):
        run = w / "runs" / "mal_resume"
        run.mkdir(parents=True, exist_ok=True)
        shutil.copy(c["mal_zip"], run / "last.pt")
        return train_args(ctx, run, "--resume")

    def export(*extra):
        from importlib.util import module_from_spec, spec_from_file_location

        def body():
            spec = spec_from_file_location("export_model", ROOT / "data_scripts" / "export_model.py")
            mod = module_from_spec(spec)
            spec.loader.exec_module(mod)
            return mod.main([str(a) for a in extra])
        return fork_run(body, w, timeout=300)

    def convert_ok():
        c = _make_checkpoints(ctx)
        new = w / "ck" / "converted.pt"
        new.unlink(missing_ok=True)
        o = export("--convert", c["format1"], new, "--trust-pickle")
        if o.rc != 0:
            return False, f"exit {o.rc}: {o.message()}"

        def call():
            from ifmatch.checkpoint import read_checkpoint

            return f"read_checkpoint: format {read_checkpoint(new)['format']}"
        ok, got = valid(run_api(call, w, timeout=120))
        if not ok:
            return ok, got
        same, what = _same_weights(c["format1"], new)
        return same, f"exit 0; {got}; weights vs the format-1 file: {what}"

    def shipped_safe():
        def call():
            import torch

            from ifmatch.checkpoint import default_checkpoint

            torch.load(default_checkpoint(), map_location="cpu", weights_only=True)
            return "torch.load(weights_only=True) of the shipped model: ok"
        return valid(run_api(call, w, timeout=120))

    def other_config():
        run = w / "runs" / "other_cfg"
        run.mkdir(parents=True, exist_ok=True)
        shutil.copy(ctx.files["ref_ckpt"], run / "last.pt")
        return one_line_error(run_cli(train_args(ctx, run, "--resume", "--set", "model.latent_dim=8"), w, timeout=300),
                              r"config")

    P = lambda pid, inp, exp, chk: Probe(pid, "checkpoint", inp, exp, chk, needs="checkpoint")  # noqa: E731
    mal = "exit 2, one line; the pickle never runs (no marker file)"
    return [
        P("K01", "match --checkpoint MAL (torch.save of an object whose unpickling writes a file)", mal,
          m("mal_zip", r"python objects|pickle|tensors")),
        P("K02", "match --checkpoint MAL (a plain pickle that writes a file)", mal, m("mal_legacy")),
        P("K03", "evaluate --checkpoint MAL", mal, evaluate("--checkpoint")),
        P("K04", "evaluate --methods surface_only --surface-only-checkpoint MAL", mal, evaluate("--surface-only-checkpoint")),
        P("K05", "train --resume with MAL as OUT/last.pt", mal, refused(resume_mal, r"python objects|pickle|tensors")),
        P("K06", "export_model.py --convert MAL NEW (without --trust-pickle)", mal,
          refused(lambda c: export("--convert", c["mal_zip"], w / "ck" / "never.pt"), r"trust-pickle")),
        P("K07", "read_checkpoint(MAL) (library)", mal, api_read("mal_zip", r"python objects|pickle|tensors")),
        P("K10", "match --checkpoint: one byte flipped in the largest tensor", "exit 2, one line (corrupt)",
          m("flip_tensor", r"corrupt|checksum|sha256")),
        P("K11", "read_checkpoint: one byte flipped in data.pkl (the pickled skeleton)", "one line, or the very "
          "contents of the good file (its sha256 verified)", same_or_refused("flip_pickle")),
        P("K12", "match --checkpoint: one byte flipped in the zip directory", "exit 2, one line", m("flip_directory", r"corrupt|damaged|unreadable")),
        P("K13", "match --checkpoint: first 10% of the file", "exit 2, one line", m("cut10", r"corrupt|unreadable")),
        P("K14", "match --checkpoint: first half of the file", "exit 2, one line", m("cut50", r"corrupt|unreadable")),
        P("K15", "match --checkpoint: last 10 bytes cut", "exit 2, one line", m("cut_end", r"corrupt|unreadable")),
        P("K16", "match --checkpoint: empty file", "exit 2, one line", m("empty", r"corrupt|unreadable|empty")),
        P("K17", "match --checkpoint: a directory", "exit 2, one line", m("folder", r"not found|director")),
        P("K18", "match --checkpoint: a text file", "exit 2, one line", m("text", r"corrupt|unreadable|not an ifmatch")),
        P("K19", "match --checkpoint: torch.save(torch.zeros(3))", "exit 2, one line", m("tensor", r"not an ifmatch")),
        P("K20", "match --checkpoint: format 3 (newer; checksum valid)", "exit 2, one line", m("format3", r"format 3|newer")),
        P("K21", "match --checkpoint: a genuine format-1 file (the old shipped model)", "exit 2, one line giving the "
          "conversion command", m("format1", r"convert")),
        P("K22", "match --checkpoint: NaN in one weight (checksum recomputed)", "exit 2, one line (NaN)",
          m("nan", r"nan")),
        P("K23", "match --checkpoint: stored template cut to 10 vertices (checksum recomputed)", "exit 2, one line "
          "(template)", m("tpl10", r"template")),
        P("K24", "match --checkpoint: template face index 10^6 (checksum recomputed)", "exit 2, one line (template)",
          m("tpl_faces", r"template")),
        P("K25", "match --checkpoint: n_shapes 5 more than the latent rows (checksum recomputed)", "exit 2, one line",
          m("n_shapes", r"n_shapes|latent|weights|shape|fit")),
        P("K26", "match --checkpoint: no sha256 entry", "exit 2, one line", m("no_sha", r"sha256|damaged")),
        P("K27", "export_model.py --convert FORMAT1 NEW --trust-pickle", "exit 0; NEW loads; same weights",
          convert_ok),
        P("K28", "export_model.py --convert FORMAT1 NEW (no --trust-pickle)", "exit 2, one line naming --trust-pickle",
          refused(lambda c: export("--convert", c["format1"], w / "ck" / "never.pt"), r"trust-pickle")),
        P("K29", "the shipped model under torch.load(weights_only=True)", "loads", shipped_safe),
        P("K30", "train --resume with last.pt of another config (model.latent_dim=8)", "exit 2, one line", other_config),
    ]


# ----------------------------------------------------------------------------------------------------------
# caches
# ----------------------------------------------------------------------------------------------------------
def _quiet_success(o: Outcome, what: str) -> tuple[bool, str]:
    if o.rc != 0:
        return False, f"exit {o.rc}: {o.message()}"
    long = [ln for ln in o.lines() if len(ln) > 400]
    if long or "Traceback" in o.stderr:
        return False, f"exit 0 but stderr has a {max(map(len, long), default=0)}-character line / a traceback"
    warn = [ln for ln in o.lines() if "cache" in ln.lower() or "rebuil" in ln.lower()]
    return True, f"exit 0; {what}; stderr: {(warn[0] if warn else 'no cache message')[:160]}"


def cache_probes(ctx) -> list[Probe]:
    match_args, train_args = _args()
    w, H = ctx.work, Path(ctx.files["humans"])

    def entries():
        return sorted((H / "preprocessed").rglob("*.npz"))

    def run_train(tag):
        return run_cli(train_args(ctx, w / "runs" / f"cache_{tag}", steps=2), w, timeout=600)

    def corrupt_shape_entry():
        e = entries()[0]
        e.write_bytes(e.read_bytes()[: e.stat().st_size // 2])
        o = run_train("cut")
        ok, got = _quiet_success(o, "entry rebuilt")
        with np.load(e) as z:  # rebuilt: reads back whole
            _ = {k: z[k] for k in z.files}
        return ok, got

    def garbage_template_entry():
        cache = Path(os.environ["IFMATCH_CACHE_DIR"]) / "preprocess"
        es = sorted(cache.glob("*.npz"))
        if not es:
            return False, f"no template cache entry under {cache}"
        es[0].write_bytes(os.urandom(5000) + b"\x00" * 100_000)
        return _quiet_success(run_train("garbage"), "template entry rebuilt")

    def stale_key():
        e = entries()
        a, b = e[0], e[1]
        shutil.copy(b, a)  # a's file now holds b's arrays and b's key
        o = run_train("stale")
        ok, got = _quiet_success(o, "stale entry rebuilt")
        if ok and _sha(a) == _sha(b):
            return False, got + " [but the stale entry was used as it was]"
        return ok, got

    return [
        Probe("X01", "cache", "a training-set cache entry cut in half, then train", "exit 0, rebuilt, one short warning",
              corrupt_shape_entry),
        Probe("X02", "cache", "the template's cache entry overwritten with random bytes, then train",
              "exit 0, rebuilt, warning lines under 400 characters", garbage_template_entry),
        Probe("X03", "cache", "stale key: shape A's entry replaced by shape B's, then train", "exit 0, A rebuilt",
              stale_key),
    ]


# ----------------------------------------------------------------------------------------------------------
# kill -9 and resume
# ----------------------------------------------------------------------------------------------------------
def _log_steps(run: Path) -> list[int]:
    rows = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines() if ln.strip()]
    return [r["step"] for r in rows]


def kill_probes(ctx) -> list[Probe]:
    match_args, train_args = _args()
    w = ctx.work
    ref = Path(ctx.files["ref_ckpt"])
    # kill times (s) drawn now, from the seed: spread over the reference run's wall time
    T = max(ctx.ref_seconds, 2.0)
    chains = [sorted(ctx.rng.uniform(0.1, 0.6, size=2) * T) for _ in range(3)]

    def chain(k, times, during_write=False):
        def check():
            run = w / "runs" / f"kill{k}"
            got = []
            for i, t in enumerate(times):
                extra = ["--resume"] if i else []
                until = None
                if during_write:
                    until = lambda: any(p.name.endswith(".tmp") for p in run.glob(".*"))  # noqa: E731
                o = run_cli(train_args(ctx, run, *extra), w, kill_after=t, until=until, timeout=900)
                got.append(f"killed at {o.seconds:.1f} s" if o.rc == -9 else f"ended (exit {o.rc}) before its kill")
            o = run_cli(train_args(ctx, run, "--resume"), w, timeout=900)
            if o.rc != 0:
                return False, f"final --resume: exit {o.rc}: {o.message()}"
            same, what = _same_weights(ref, run / "last.pt")
            steps = _log_steps(run)
            tmp = [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
            ok = same and steps == list(range(1, 21)) and not tmp
            return ok, (f"{'; '.join(got)}; resumed: {what} vs the uninterrupted run; log steps "
                        f"{'1..20 once each' if steps == list(range(1, 21)) else str(steps[:5]) + '...'}"
                        + (f"; stale {tmp}" if tmp else "; no .tmp left"))
        return check

    E = w / "ev_kill"
    ev = ["evaluate", "--benchmark", ctx.files["bench"], "--out", E, "--methods", "ifmatch", "--checkpoint", ref,
          "--no-progress", *FAST_FIT]

    def evaluate_kill():
        pairs = lambda: sorted(E.rglob("pairs/**/*.json"))  # noqa: E731
        o = run_cli(ev, w, until=lambda: len(pairs()) >= 1, timeout=900)
        before = {p: (p.stat().st_mtime_ns, _sha(p)) for p in pairs()}
        if o.rc != -9:
            return False, f"evaluate ended (exit {o.rc}) before it could be killed: {o.message()}"
        o2 = run_cli(ev, w, timeout=900)
        if o2.rc != 0:
            return False, f"rerun: exit {o2.rc}: {o2.message()}"
        kept = all(p.exists() and (p.stat().st_mtime_ns, _sha(p)) == v for p, v in before.items())
        said = [ln for ln in o2.stdout.splitlines() if "reused" in ln]
        total = len(pairs())
        ok = kept and bool(said) and len(before) >= 1
        return ok, (f"killed with {len(before)} of {total} pairs done; rerun exit 0, those pair files untouched: "
                    f"{kept}; {said[0].strip()[:120] if said else 'no reuse reported'}")

    def fits_corrupt():
        fits = sorted((E / "fits").rglob("*.npz")) if (E / "fits").exists() else []
        if not fits:
            return False, "no fit cache under OUT/fits"
        fits[0].write_bytes(fits[0].read_bytes()[:200])
        o = run_cli(ev + ["--fresh"], w, timeout=900)
        return _quiet_success(o, "fit refitted")

    return [
        *[Probe(f"R0{k + 1}", "kill -9", f"train killed at {', '.join(f'{t:.1f}' for t in ts)} s, then --resume",
                "the final weights bit-identical to the uninterrupted run; log 1..20; no .tmp left", chain(k, ts))
          for k, ts in enumerate(chains)],
        Probe("R04", "kill -9", "train killed while a checkpoint .tmp exists (else at 60%), twice, then --resume",
              "bit-identical to the uninterrupted run", chain(3, [0.6 * T, 0.6 * T], during_write=True)),
        Probe("R05", "kill -9", "evaluate killed after its first finished pair, then rerun",
              "finished pairs not refitted (files untouched, reuse reported)", evaluate_kill),
        Probe("X04", "cache", "evaluate: a fit cache entry cut to 200 bytes, rerun with --fresh",
              "exit 0, refitted, no long warning", fits_corrupt),
    ]


# ----------------------------------------------------------------------------------------------------------
# concurrency and determinism
# ----------------------------------------------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            if ppid == pid:
                out.append(int(d.name))
    return out


def concurrency_probes(ctx) -> list[Probe]:
    match_args, train_args = _args()
    w, H = ctx.work, Path(ctx.files["humans"])
    lock_run = w / "runs" / "lock"
    state: dict = {}

    def second_training():
        def start_second():
            if not (lock_run / "log.jsonl").exists():
                return False
            state["b"] = run_cli(train_args(ctx, lock_run, "--resume", steps=100000), w, timeout=600)
            return True
        o = run_cli(train_args(ctx, lock_run, steps=100000), w, until=start_second, timeout=900)
        if "b" not in state:
            return False, f"the first training ended (exit {o.rc}) before it could be doubled: {o.message()}"
        return one_line_error(state["b"], r"lock|running|in use|pid|busy")

    def stale_lock():
        o = run_cli(train_args(ctx, lock_run, "--resume", steps=1), w, timeout=600)
        return valid(o)

    def humans_again():
        before = json.dumps(_tree(H))
        ok, got = one_line_error(run_cli(["data", "humans", "--out", H, "--n-train", "2", "--seed", "7",
                                          "--topology", "notoes_collapse10pc", "--no-progress"], w, timeout=600),
                                 r"overwrite|empty")
        if ok and json.dumps(_tree(H)) != before:
            return False, got + " [but the folder changed]"
        return ok, got

    def workers_die():
        mesh_dir = w / "files" / "many"
        mesh_dir.mkdir(exist_ok=True)
        for p in sorted((H / "meshes").glob("*.ply")):
            shutil.copy(p, mesh_dir / p.name)
        seen: dict = {}

        def body():  # the forked child is `ifmatch preprocess`; its pool workers are its descendants
            from ifmatch import cli

            return cli.main(["preprocess", str(mesh_dir), "--out", str(w / "pre_kill"), "--workers", "2",
                             "--n-volume", "400000", "--quiet"])

        def until():
            for p in _children(os.getpid()):
                ws = _descendants(p)
                if len(ws) >= 2:
                    seen["workers"] = ws
                    return True
            return False
        o = fork_run(body, w, until=until, timeout=600)
        if "workers" not in seen:
            return False, f"preprocess ended (exit {o.rc}) before its workers were seen"
        deadline = time.time() + 20
        while time.time() < deadline and any(_alive(p) for p in seen["workers"]):
            time.sleep(0.2)
        left = [p for p in seen["workers"] if _alive(p)]
        for p in left:  # clean up what the probe found (its own grandchildren), by pid
            os.kill(p, signal.SIGKILL)
        return not left, (f"parent killed -9; {len(seen['workers'])} worker process(es) "
                          + ("all gone within 20 s" if not left else f"{len(left)} still running after 20 s"))

    return [
        Probe("N01", "concurrency", "train into a folder while another training runs there (--resume)",
              "exit 2, one line: the folder is in use (pid)", second_training),
        Probe("N02", "concurrency", "after that first training is killed -9: train --resume",
              "exit 0: a dead process's lock does not block", stale_lock),
        Probe("N03", "concurrency", "data humans into the non-empty humans folder (no --overwrite)",
              "exit 2, one line; the folder unchanged", humans_again),
        Probe("N04", "concurrency", "data open-world into a non-empty folder (no --overwrite)", "exit 2, one line",
              lambda: one_line_error(run_cli(["data", "open-world", "--out", H, "--n-bodies", "2", "--no-progress"],
                                             w, timeout=600), r"overwrite|empty")),
        Probe("N05", "concurrency", "preprocess --workers 2 killed -9 while its workers run",
              "the worker processes end with their parent", workers_die),
    ]


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        kids = _children(todo.pop())
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        st = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return st != "Z"
    except OSError:
        return False


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): _sha(p) for p in sorted(Path(folder).rglob("*"))
            if p.is_file() and "preprocessed" not in p.parts}


def determinism_probes(ctx) -> list[Probe]:
    match_args, train_args = _args()
    w, H = ctx.work, Path(ctx.files["humans"])

    def twice(argv_of, compare):
        def check():
            outs = []
            for i in range(2):
                o = run_cli(argv_of(i), w, timeout=900)
                if o.rc != 0:
                    return False, f"run {i + 1}: exit {o.rc}: {o.message()}"
                outs.append(o)
            return compare()
        return check

    def maps_equal(a, b):
        def cmp():
            x, y = Path(a).read_text().splitlines(), Path(b).read_text().splitlines()
            diff = sum(p != q for p, q in zip(x, y)) + abs(len(x) - len(y))
            return diff == 0, f"two runs: {len(x)} lines, {diff} differ"
        return cmp

    def humans_cmp():
        a, b = _tree(H), _tree(w / "humans2")
        diff = [k for k in a if a.get(k) != b.get(k)] + [k for k in b if k not in a]
        return not diff, f"{len(a)} files, {len(diff)} differ" + (f" ({diff[:3]})" if diff else " (byte-identical)")

    def variants_cmp():
        a, b = _tree(Path(ctx.files["bench"])), _tree(w / "bench2")
        diff = [k for k in a if a.get(k) != b.get(k)] + [k for k in b if k not in a]
        return not diff, f"{len(a)} files, {len(diff)} differ" + (f" ({diff[:3]})" if diff else " (byte-identical)")

    m1, m2, s1, s2 = (w / f"det_{n}.txt" for n in ("ref1", "ref2", "ship1", "ship2"))
    ship_fit = [x for kv in FAST_FIT[1::2] if kv != "infer.init=mean" for x in ("--set", kv)]
    return [
        Probe("G01", "determinism", "match SRC TGT twice (the quick reference model, seed 0)", "identical maps",
              twice(lambda i: match_args(ctx, out=(m1, m2)[i]), maps_equal(m1, m2))),
        Probe("G02", "determinism", "match SRC TGT twice (the shipped model, retrieval init, few steps)",
              "identical maps", twice(lambda i: ["match", ctx.files["src"], ctx.files["tgt"], "--out", (s1, s2)[i],
                                                 *ship_fit], maps_equal(s1, s2))),
        Probe("G03", "determinism", "data humans twice, same seed (a second folder)", "byte-identical files",
              lambda: (lambda o: humans_cmp() if o.rc == 0 else (False, f"exit {o.rc}: {o.message()}"))(
                  run_cli(["data", "humans", "--out", w / "humans2", "--n-train", "3", "--n-test", "3", "--seed",
                           str(ctx.seed), "--topology", "notoes_collapse10pc", "--no-progress"], w, timeout=900))),
        Probe("G04", "determinism", "data variants twice, same seed", "byte-identical files",
              lambda: (lambda o: variants_cmp() if o.rc == 0 else (False, f"exit {o.rc}: {o.message()}"))(
                  run_cli(["data", "variants", "--data", H, "--out", w / "bench2", "--variants", "noisy_cloud",
                           "--seed", "0"], w, timeout=600))),
        Probe("G05", "determinism", "train the reference run again into a fresh folder", "bit-identical weights",
              lambda: (lambda o: _same_weights(ctx.files["ref_ckpt"], w / "runs" / "ref2" / "last.pt")
                       if o.rc == 0 else (False, f"exit {o.rc}: {o.message()}"))(
                  run_cli(train_args(ctx, w / "runs" / "ref2"), w, timeout=900))),
    ]
