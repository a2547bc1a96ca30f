"""bench.md: the results as markdown tables (phases, precisions, workers, start-up, projection)."""

from __future__ import annotations

import json
import math
from typing import Any

from harness import GRID_BOUND_TARGET, PHASE_NAMES, PHASES, ROOT


def fmt_ratio(r: dict[str, Any]) -> str:
    if r["kind"] == "fraction_of_bound":
        return f"{100 * r['ratio']:.0f}% of bound"
    return f"{r['ratio']:.1f}x faster"


def fmt_target(r: dict[str, Any]) -> str:
    if r["kind"] == "fraction_of_bound":
        return f">= {100 * r['target']:.0f}%"
    return f">= {r['target']:g}x"


def _ref_cells(r: dict[str, Any] | None) -> list[str]:
    """The reference, its time, our ratio, the target and ok columns of a phase row."""
    if not r:
        return ["", "", "", "", ""]
    return [r["ref"], f"{r['ref_s']:.2f}", fmt_ratio(r), fmt_target(r), "yes" if r["ok"] else "NO"]


def markdown(results: dict[str, Any]) -> str:
    m = results["meta"]
    lines = [
        "# realctl bench",
        "",
        f"{m['started']} on {m['host']} ({m['cpu_count']} cores, torch {m['torch']}, "
        f"1 thread); load average {m['loadavg_start']} at start, {m['loadavg_end']} at end; "
        f"bench took {m['bench_wall_s']:.0f} s. Mode: {m['mode']}.",
        "",
        f"CPU kind {m['cpu_kind']} (torch kernels {m['cpu_capability']}), native bf16 matrix "
        f"units: {'yes' if m['bf16_units'] else 'no'}; precision auto picks "
        + ", ".join(f"{e} {p}" for e, p in m["auto_precision"].items())
        + ".",
        "",
        "## One paper-profile iteration by phase (REAL eps=0, seed 0)",
        "",
        "| env | phase | time (s) | share | reference | ref (s) | ours vs ref | target | ok |",
        "|---|---|---:|---:|---|---:|---:|---:|:-:|",
    ]
    ref_of = {"model_fit": "model_fit", "imagination": "imagination", "eval": "evaluation"}
    for env in ("cartpole", "pendulum"):
        e = results["envs"].get(env)
        if not e:
            continue
        it = e["iteration"]
        for p in PHASES:
            r = e["refs"].get(ref_of.get(p, ""), None)
            cells = [env, PHASE_NAMES[p], f"{it[p]:.3f}", f"{100 * it[p] / it['total']:.0f}%"]
            cells += _ref_cells(r)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append(
            f"| {env} | **iteration** | **{it['total']:.2f}** | 100% | "
            f"eval return {e['eval_return_at_timed_iteration']} | | | | |"
        )
    fl = results["envs"].get("frozenlake")
    if fl:
        c = fl["cell"]
        names = {
            "eval": "evaluation",
            "collect": "collect",
            "model_fit": "model fit",
            "imagination": "imagination + both players' Q-learning",
            "other": "other",
        }
        for p in ("collect", "model_fit", "imagination", "eval", "other"):
            t = c["phases"].get(p, 0.0)
            r = fl["refs"].get(ref_of.get(p, ""), None)
            share = f"{100 * t / c['total_s']:.0f}%"
            cells = ["frozenlake (whole cell)", names[p], f"{t:.3f}", share]
            cells += _ref_cells(r)
            lines.append("| " + " | ".join(cells) + " |")
        lines.append(
            f"| frozenlake | **paper cell ({c['iterations']} iterations)** | "
            f"**{c['total_s']:.2f}** | 100% | one core, in-process | | | < {c['target_s']:g} s | "
            f"{'yes' if c['ok'] else 'NO'} |"
        )
    if fl and "numerics" in fl:
        nm = fl["numerics"]
        lines += [
            "",
            f"FrozenLake numerics: the cell takes {nm['portable_s']:.2f} s with portable "
            f"numerics ({nm['in_effect']['portable']}) against {nm['native_s']:.2f} s on "
            f"native kernels ({nm['in_effect']['native']}): {nm['ratio']:.2f}x "
            f"(medians of {nm['rounds']} alternated fresh processes).",
        ]
    prec_rows = [
        (env, e["refs"]["model_fit"])
        for env, e in results["envs"].items()
        if env != "frozenlake" and "precisions" in e["refs"].get("model_fit", {})
    ]
    if prec_rows:
        lines += [
            "",
            "## Model fit by precision (same rounds, 100 epochs on the full buffer)",
            "",
            "| env | precision | bare loop (samples/s) | fit (s) | bound (s) | fit / bound "
            "| fit / fastest bound | fit speed-up over fp32 |",
            "|---|---|---:|---:|---:|---:|---:|---:|",
        ]
        for env, r in prec_rows:
            for p, v in r["precisions"].items():
                up = r["precisions"]["fp32"]["fit_s"] / v["fit_s"]
                mark = " (auto)" if p == r["precision"] else ""
                if p == "bf16" and not m["bf16_units"]:
                    mark += " (emulated here: no native bf16 units)"
                elif p == "bf16":
                    mark += f" (target >= {r['bf16_speedup_target']:g}x: "
                    mark += "yes)" if r["bf16_speedup_ok"] else "NO)"
                lines.append(
                    f"| {env} | {p} | {v['bare_samples_per_s']:,.0f} | {v['fit_s']:.2f} | "
                    f"{v['bound_s']:.2f} | {100 * v['fraction_of_bound']:.0f}% | "
                    f"{100 * v['fraction_of_fastest_bound']:.0f}% | {up:.2f}x{mark} |"
                )
        lines += [""] + [
            f"{env}: the default's iteration {r['default_iteration_vs_fp32']:.2f}x "
            f"`--precision fp32`'s (auto = {r['precision']}; the fastest bound is "
            f"{r['fastest_precision']}'s)."
            for env, r in prec_rows
        ]
    lines += ["", "Notes on the references:", ""]
    for env, e in results["envs"].items():
        for k, r in e["refs"].items():
            lines.append(f"- {env} {k}: {r['note']}.")
        if "iteration" in e:
            fit_w, ref = e["iteration"]["model_fit"], e["refs"]["model_fit"]["ref_s"]
            lines.append(
                f"- {env} model fit in the table's iteration itself: {fit_w:.2f} s = "
                f"{100 * ref / fit_w:.0f}% of the bound (the ratio column is the in-process "
                "rounds' median)."
            )
    if any("worker" in e for e in results["envs"].values()):
        lines += [
            "",
            "## Worker processes, as the runner starts them",
            "",
            "| cell | started by | iterations run | wall (s) | CPU (s) | first progress (s) "
            "| start-up est. (s) | after last progress (s) | peak RSS (MiB) | < 1 GiB |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|:-:|",
        ]
        preloads = []
        for env, e in results["envs"].items():
            for key in ("worker_spawn", "worker"):
                w = e.get(key)
                if not w:
                    continue
                how = w.get("method", "spawn")
                if w.get("server_preload_s") is not None:
                    preloads.append(f"{env} {w['server_preload_s']:.2f} s")
                lines.append(
                    f"| {env} | {how} | {w['iterations']} | {w['wall_s']:.1f} | "
                    f"{w['cpu_s']:.1f} | {w['first_progress_s']:.2f} | {w['startup_s']:.2f} | "
                    f"{w['tail_s']:.2f} | {w['peak_rss_mib']:.0f} | "
                    f"{'yes' if w['rss_ok'] else 'NO'} |"
                )
        lines += [
            "",
            "Start-up est. = first progress line minus the first iteration's own "
            "work (FrozenLake: the median iteration; others: iteration 1's time/* sum). "
            "forkserver: forked from `realctl.execution.forkserver` (the runner's default on "
            "Linux), whose own start (imports and warm-up, once per `realctl run`) is not in "
            "the row: "
            + (", ".join(preloads) or "n/a")
            + ". spawn: a fresh `python -m realctl.execution.worker`. A forked worker's peak RSS "
            "counts the server's pages it shares.",
        ]
    su = results.get("startup")
    if su:
        lines += [
            "",
            "## Worker start-up breakdown (fresh interpreter, min of 2)",
            "",
            "| step | s |",
            "|---|---:|",
        ]
        for k, v in su.items():
            if k != "loadavg":
                lines.append(f"| {k} | {v:.2f} |")
        lines.append(f"\nload average {su['loadavg']}")
    pr = results.get("projection")
    if pr:
        lines += [
            "",
            "## Projection: paper grids (50 cells each) on 2 cores, 2 workers",
            "",
            "| grid | per cell (s) | grid wall-clock | sum of phase bounds | x bound | "
            "target | ok | method |",
            "|---|---:|---:|---:|---:|---:|:-:|---|",
        ]
        rows = list(pr.items())
        if len(rows) > 1:
            rows.append(
                (
                    "**all grids**",
                    {
                        "cell_s": math.nan,
                        "grid_s": sum(p["grid_s"] for p in pr.values()),
                        "bound_grid_s": sum(p["bound_grid_s"] for p in pr.values()),
                        "method": "sum of the rows above",
                    },
                )
            )
        for env, p in rows:
            x = p["grid_s"] / p["bound_grid_s"]
            cell = "" if math.isnan(p["cell_s"]) else f"{p['cell_s']:.0f}"
            lines.append(
                f"| {env} | {cell} | {p['grid_s'] / 60:.1f} min "
                f"({p['grid_s'] / 3600:.2f} h) | {p['bound_grid_s'] / 60:.1f} min | {x:.2f}x | "
                f"<= {GRID_BOUND_TARGET}x | {'yes' if x <= GRID_BOUND_TARGET else 'NO'} | "
                f"{p['method']} |"
            )
        lines.append("")
        for env, p in pr.items():
            if "grid_worker_s" in p:
                lines.append(
                    f"- {env}: with the worker's own iteration-2 fit instead: "
                    f"{p['grid_worker_s'] / 3600:.1f} h; without flushing denormals: "
                    f"{p['grid_no_flush_s'] / 3600:.1f} h."
                )
        grid = ROOT / "bench" / "out" / "grid_frozenlake_paper.json"
        if grid.is_file():
            g = json.loads(grid.read_text())
            lines.append(
                f"- frozenlake, measured through `{g['command']}`: {g['wall_s'] / 60:.1f} min, "
                f"{g['status']}, per cell median {g['cell_s']['median']:.1f} s "
                f"(min {g['cell_s']['min']:.1f}, max {g['cell_s']['max']:.1f}), load "
                f"{g['loadavg']['start']} -> {g['loadavg']['end']}."
            )
        tot = sum(p["grid_s"] for p in pr.values())
        lines.append(f"\nAll measured grids: {tot / 3600:.1f} h at this load.")
    for n in m.get("notes", []):
        lines.append(f"\n{n}")
    return "\n".join(lines) + "\n"
