"""MCTS speed side by side in one process: recede vs mctx (JAX, CPU) vs LightZero's C++ tree.

    /work/bench-mcts-venv/bin/python benchmarks/mcts_speed.py            # full run (quiet machine)
    /work/bench-mcts-venv/bin/python benchmarks/mcts_speed.py --quick    # smoke run

(the venv comes from ``benchmarks/setup_mcts_peers.sh``). The workload is issue 4's (see
``_mcts_peers.py``): 50 simulations, A = 9 and 2, B = 1, 16, 256. For every (A, B) the libraries
run interleaved, one timed round each in a rotating order, repeated; the table gives medians of
searches/s (simulations/s = 50x) and the median of the per-round ratios recede / peer.

Before timing, a correctness check runs the same workload on both sides: the torch and JAX models
agree, and with the noise switched off recede's visit counts equal mctx's (pUCT with mctx's
parent-and-siblings Q normalisation, and Gumbel MuZero with ``batched_rounds=False``; the
default batched rounds rank a round's actions once, so a few rows may differ: reported); LightZero
(different unvisited-Q rule and min-max details) is compared on the root value and the most visited action.

Results: ``benchmarks/results/mcts_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="short smoke run (few rounds; timings indicative only)")
    p.add_argument("--actions", type=int, nargs="+", default=[9, 2])
    p.add_argument("--batch", type=int, nargs="+", default=[1, 16, 256])
    p.add_argument("--libs", nargs="+", default=["recede", "mctx", "lightzero"])
    p.add_argument("--rounds", type=int, default=None, help="timed rounds per library and shape (default 7, quick 2)")
    p.add_argument("--round-seconds", type=float, default=None,
                   help="target length of one round (default 0.5, quick 0.15)")
    p.add_argument("--threads", type=int, default=None,
                   help="intra-op threads for torch and XLA (default: each library's own default)")
    p.add_argument("--skip-check", action="store_true")
    p.add_argument("--out", type=Path, default=HERE / "results")
    return p.parse_args()


def main() -> None:
    args = parse()
    if args.threads is not None:  # must precede the jax import
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false "
                                   f"intra_op_parallelism_threads={args.threads}").strip()
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import numpy as np
    import torch

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    import _mcts_peers as peers

    rounds = args.rounds or (2 if args.quick else 7)
    round_s = args.round_seconds or (0.15 if args.quick else 0.5)
    available, missing = [], {}
    for lib in args.libs:
        try:
            __import__({"recede": "recede.planners.mcts", "mctx": "mctx", "lightzero": "lzero.mcts"}[lib])
            available.append(lib)
        except ImportError as e:  # a peer missing from this venv is reported, not hidden
            missing[lib] = f"{type(e).__name__}: {e}"
            print(f"[skip] {lib}: {missing[lib]}", file=sys.stderr)
    versions = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
                "torch_threads": torch.get_num_threads(), "cpus": os.cpu_count()}
    for mod, name in (("jax", "jax"), ("mctx", "mctx"), ("numba", "numba")):
        try:
            versions[name] = getattr(__import__(mod), "__version__", "?")
        except ImportError:
            pass
    try:
        from importlib.metadata import version

        versions["lightzero"] = version("LightZero")
    except Exception:  # noqa: BLE001 - metadata lookup only, for the record
        pass

    checks = {} if args.skip_check else correctness(peers, available, args.actions)
    results = []
    for A in args.actions:
        wl = peers.Workload.make(A, b_max=max(args.batch))
        for B in args.batch:
            entries = []
            for lib in available:
                for policy in peers.POLICIES[lib]:
                    t0 = time.perf_counter()
                    fn = peers.MAKERS[lib](wl, B, policy)
                    fn()  # compile / warm up
                    first = time.perf_counter() - t0
                    t1 = time.perf_counter()
                    fn()
                    one = max(time.perf_counter() - t1, 1e-4)
                    entries.append({"lib": lib, "policy": policy, "fn": fn, "setup_s": first,
                                    "n": max(1, int(round_s / one)), "rates": []})
            for r in range(rounds):
                order = entries[r % len(entries):] + entries[: r % len(entries)]
                for e in order:
                    t = time.perf_counter()
                    for _ in range(e["n"]):
                        e["fn"]()
                    e["rates"].append(e["n"] * B / (time.perf_counter() - t))
            for e in entries:
                med = statistics.median(e["rates"])
                row = {"A": A, "B": B, "lib": e["lib"], "policy": e["policy"], "searches_per_s": med,
                       "simulations_per_s": med * peers.SIMS, "rounds": e["rates"],
                       "first_call_s": e["setup_s"]}
                results.append(row)
            # per-round ratios recede / peer, same policy
            for e in entries:
                if e["lib"] == "recede":
                    continue
                mine = next((x for x in entries if x["lib"] == "recede" and x["policy"] == e["policy"]), None)
                if mine is None:
                    continue
                ratios = [a / b for a, b in zip(mine["rates"], e["rates"], strict=True)]
                row = next(x for x in results if x["A"] == A and x["B"] == B and x["lib"] == e["lib"]
                           and x["policy"] == e["policy"])
                row["recede_ratio_median"] = statistics.median(ratios)
                row["recede_ratio_rounds"] = ratios
            line = "  ".join(f"{x['lib']}/{x['policy']} {x['searches_per_s']:.0f}" for x in results
                             if x["A"] == A and x["B"] == B)
            print(f"A={A} B={B}: searches/s  {line}", flush=True)

    out = {"quick": args.quick, "rounds": rounds, "round_seconds": round_s, "threads": args.threads,
           "versions": versions, "missing": missing, "notes": peers.NOTES, "checks": checks,
           "results": results}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mcts_speed.json").write_text(json.dumps(out, indent=1) + "\n")
    (args.out / "mcts_speed.md").write_text(markdown(out))
    print(markdown(out))


def correctness(peers, available: list[str], actions: list[int]) -> dict:
    """Same workload on both sides: models agree; deterministic searches agree with mctx exactly."""
    import numpy as np
    import torch

    out: dict = {}
    B = 16
    for A in actions:
        wl = peers.Workload.make(A, b_max=B)
        res: dict = {}
        if "recede" in available and "mctx" in available:
            import jax
            import jax.numpy as jnp

            tm = peers.TorchModel(wl, B)
            a = torch.arange(B) % A
            _, _, lg_t, v_t, ns_t = tm.recurrent(tm.roots, a)
            p = {k: jnp.asarray(v) for k, v in wl.weights.items()}
            x = jnp.concatenate([jnp.asarray(wl.roots[:B]), jax.nn.one_hot(jnp.asarray(a.numpy()), A)], axis=1)
            ns_j = jnp.tanh(jax.nn.relu(x @ p["Wd1"] + p["bd1"]) @ p["Wd2"] + p["bd2"])
            o_j = jax.nn.relu(ns_j @ p["Wp1"] + p["bp1"]) @ p["Wp2"] + p["bp2"]
            res["model_max_abs_diff"] = float(max(np.abs(np.asarray(ns_j) - ns_t.numpy()).max(),
                                                  np.abs(np.asarray(o_j[:, :A]) - lg_t.numpy()).max(),
                                                  np.abs(np.asarray(o_j[:, A]) - v_t.numpy()).max()))
            for policy in ("puct", "gumbel", "gumbel-batched-rounds"):
                kw = {"batched_rounds": policy != "gumbel"} if policy.startswith("gumbel") else {}
                mine = peers.make_recede(wl, B, policy.split("-")[0], deterministic=True, **kw)(full=True)
                theirs = peers.make_mctx(wl, B, policy.split("-")[0], deterministic=True)(full=True)
                mv, tv = mine.visit_counts.numpy(), peers.mctx_visits(theirs)
                res[f"{policy}_rows_equal_visits_vs_mctx"] = f"{int((mv == tv).all(1).sum())}/{B}"
                same = int((mine.action.numpy() == np.asarray(theirs.action)).sum())
                res[f"{policy}_same_action_vs_mctx"] = f"{same}/{B}"
                res[f"{policy}_max_abs_diff_action_weights_vs_mctx"] = float(
                    np.abs(mine.action_weights.numpy() - np.asarray(theirs.action_weights)).max())
                res[f"{policy}_max_abs_diff_root_value_vs_mctx"] = float(
                    np.abs(mine.root_value.numpy() - np.asarray(theirs.search_tree.summary().value)).max())
        if "recede" in available and "lightzero" in available:
            tree_norm = _recede_tree_puct(peers, wl, B)
            visits, values = peers.make_lightzero(wl, B, "puct", deterministic=True)(full=True)
            same = int((tree_norm.visit_counts.numpy().argmax(1) == visits.argmax(1)).sum())
            res["puct_same_most_visited_vs_lightzero"] = f"{same}/{B}"
            res["puct_max_abs_diff_root_value_vs_lightzero"] = float(
                np.abs(tree_norm.root_value.numpy() - values).max())
            res["puct_mean_abs_diff_visit_frac_vs_lightzero"] = float(np.abs(
                tree_norm.action_weights.numpy() - visits / visits.sum(1, keepdims=True)).mean())
        out[f"A={A}"] = res
        print(f"check A={A}: {json.dumps(res)}", flush=True)
    return out


def _recede_tree_puct(peers, wl, B):
    import torch

    from recede.planners.mcts import MuZeroSearch

    model = peers.TorchModel(wl, B)
    with torch.no_grad():
        lg, v = model.predict(model.roots)
        return MuZeroSearch(num_simulations=peers.SIMS, dirichlet_fraction=0.0, temperature=0.0)(
            model.recurrent, lg, v, model.roots)


def markdown(out: dict) -> str:
    lines = ["# MCTS speed: recede vs mctx vs LightZero", "",
             f"{'Smoke run (--quick): indicative only. ' if out['quick'] else ''}"
             f"Searches/s (median of {out['rounds']} interleaved rounds); simulations/s = 50 x searches/s. "
             "Ratio = median over rounds of recede / peer (same policy, same round).", "",
             "| A | B | library | policy | searches/s | simulations/s | recede / this |",
             "|---|---|---|---|---:|---:|---:|"]
    for r in out["results"]:
        ratio = f"{r['recede_ratio_median']:.2f}x" if "recede_ratio_median" in r else ""
        lines.append(f"| {r['A']} | {r['B']} | {r['lib']} | {r['policy']} | {r['searches_per_s']:,.0f} | "
                     f"{r['simulations_per_s']:,.0f} | {ratio} |")
    lines += ["", "Correctness (same workload, noise off):", ""]
    for k, v in out["checks"].items():
        lines.append(f"- {k}: " + ", ".join(f"{a} = {b}" for a, b in v.items()))
    lines += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in out["versions"].items()),
              f"Threads: {out['threads'] or 'library defaults'}", ""]
    if out["missing"]:
        lines += ["Missing peers: " + "; ".join(f"{k} ({v})" for k, v in out["missing"].items()), ""]
    lines += ["Notes:", ""] + [f"- {k}: {v}" for k, v in out["notes"].items()] + [""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
