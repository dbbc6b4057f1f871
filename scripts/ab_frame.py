"""Paired A/B of the streamed frame: an earlier revision of sparsenav against the working tree, in one process.

    .venv/bin/python scripts/ab_frame.py --base REV --model MODEL [--kitti ../shared/data/kitti] [--sequence 07]
        [--frames 0:160] [--rounds 8]

The development VM's speed swings 2-4x within minutes, so two ``sparsenav bench pipeline`` runs minutes apart
cannot tell a 5 % change from the machine. Here the package at git revision REV is extracted to a temporary
folder as ``sparsenav_base`` (its imports rewritten) and both versions stream the same frames with the same
model file through their own ``Navigator``, one thread, in alternating rounds (ABBA order); each round's mean
ms a frame is paired with the other version's round next to it. Prints the rounds' minimum and median for each
and the median of the paired differences. MODEL: a model file both versions can load (``sparsenav train``, or a
fold's ``model.npz`` of ``sparsenav loso --out``). A development tool, not run by CI.
"""

from __future__ import annotations

import argparse
import gc
import io
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def extract_base(rev: str, dest: Path) -> None:
    """``src/sparsenav`` of git revision ``rev`` as the package ``dest/sparsenav_base`` (imports rewritten; the
    model file's format names kept, so that both versions read the same files)."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src/sparsenav"], capture_output=True, check=False)
    if tar.returncode != 0:
        raise SystemExit(f"ab_frame: git archive {rev} failed: {tar.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(tar.stdout)) as t:
        t.extractall(dest, filter="data")
    pkg = dest / "sparsenav_base"
    (dest / "src" / "sparsenav").rename(pkg)
    for py in pkg.rglob("*.py"):
        s = py.read_text()
        s = re.sub(r"\bsparsenav\.", "sparsenav_base.", s)
        s = re.sub(r"\bfrom sparsenav import\b", "from sparsenav_base import", s)
        s = re.sub(r'"sparsenav_base\.([a-z]+(?:-[a-z]+)+)"', r'"sparsenav.\1"', s)  # file format names
        py.write_text(s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="git revision to compare against (e.g. HEAD~3)")
    ap.add_argument("--model", required=True, help="a model file both versions load")
    ap.add_argument("--kitti", default="../shared/data/kitti")
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--frames", default="0:160", help="A:B, the frames streamed")
    ap.add_argument("--rounds", type=int, default=8, help="timed rounds of each version, after one warm-up each")
    a = ap.parse_args(argv)

    import numpy as np

    from sparsenav.bench.machine import one_thread
    from sparsenav.data.base import parse_frame_range
    from sparsenav.data.sources import SourceSpec, open_source
    from sparsenav.errors import SparsenavError

    one_thread()
    with tempfile.TemporaryDirectory(prefix="sparsenav-ab-") as tmp:
        extract_base(a.base, Path(tmp))
        sys.path.insert(0, tmp)
        import sparsenav_base.config.runtime as RB
        import sparsenav_base.runtime.stream as SB
        import sparsenav_base.training.model as MB

        import sparsenav.config.runtime as RN
        import sparsenav.runtime.stream as SN
        import sparsenav.training.model as MN

        try:
            i0, i1 = parse_frame_range(a.frames)
            seq = open_source(SourceSpec("kitti", path=a.kitti, sequence=a.sequence, frames=(i0, i1)))
            frames = [seq.frame(i) for i in range(len(seq))]
            sides = {"base": (SB, MB.NavigationModel.load(a.model), RB), "new": (SN, MN.NavigationModel.load(a.model), RN)}
        except (SparsenavError, OSError) as e:
            print(f"ab_frame: {e}", file=sys.stderr)
            return 2

        def stream(key: str) -> float:
            S, model, R = sides[key]
            nav = S.Navigator(model, seq.camera, R.RuntimeConfig(orb_thread=False))
            ms = []
            for i, f in enumerate(frames):
                t0 = time.perf_counter()
                r = nav.process(f, float(seq.timestamps[i]), i)
                if r.ready:
                    ms.append((time.perf_counter() - t0) * 1e3)
            nav.close()
            return float(np.mean(ms))

        stream("base"), stream("new")
        gc.collect()
        res: dict[str, list[float]] = {"base": [], "new": []}
        for r in range(a.rounds):
            for key in (("base", "new") if r % 2 else ("new", "base")):
                res[key].append(stream(key))
        b, n = np.array(res["base"]), np.array(res["new"])
        print(f"{a.base} against the working tree, {a.model} on KITTI {a.sequence}[{a.frames}], one thread, {a.rounds} rounds each")
        print(f"base: min {b.min():.2f} median {np.median(b):.2f} ms a frame | new: min {n.min():.2f} median {np.median(n):.2f}")
        d = b - n
        print(f"paired difference (base - new): median {np.median(d):+.3f} ms ({100 * np.median(d / b):+.1f} %), "
              f"range {d.min():+.3f} to {d.max():+.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
