"""frontier.json, frontier.png and frontier.md of a move-time sweep."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from codegen.design.frontier import METHODS  # noqa: E402
from codegen.report.design_report import METHOD_LABEL  # noqa: E402


def _fig(data: dict, path: Path) -> None:
    fig, ax = plt.subplots(1, 2, figsize=(13, 5), sharey=True)
    f = data["f_n_hz"]
    for j, m in enumerate(METHODS):
        pts = sorted((p["methods"][m]["arrival_s"], p["methods"][m]) for p in data["points"] if m in p["methods"])
        if not pts:
            continue
        t = [a * f for a, _ in pts]
        ax[0].semilogy(t, [v["ratio_nominal"] for _, v in pts], "o-", color=f"C{j}", label=METHOD_LABEL.get(m, m))
        ax[1].semilogy(t, [v["ratio_worst_band"] for _, v in pts], "o-", color=f"C{j}", label=METHOD_LABEL.get(m, m))
    lo, hi = min(data["band_stiffness_scales"]), max(data["band_stiffness_scales"])
    for a, title in zip(ax, ("nominal plant", f"worst over stiffness x [{lo:g}, {hi:g}]")):
        for b in data["bounds"]:
            a.axhline(b, color="k", ls=":", lw=1)
        a.set(xlabel="arrival time x f_N [first-mode periods]", title=f"Residual ratio: {title}")
        a.grid(alpha=0.3, which="both")
    ax[0].set_ylabel("peak residual / peak dynamic deflection")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(t: float | None, f: float) -> str:
    return "not reached" if t is None else f"{t:.3f} s ({t * f:.2f}/f_N)"


def verdict(data: dict, bound: float = 0.05) -> str:
    """Does the robust invariant method reach ``bound`` over the band earlier than ZVD and EI?"""
    f = data["f_n_hz"]
    sh = data["shortest_arrival_s"]
    key = f"{bound:g}"
    if key not in sh.get("robust", {}):
        return ""
    rb = sh["robust"][key]["band_s"]
    rivals = {m: sh[m][key]["band_s"] for m in ("zvd", "ei") if m in sh}
    known = {m: t for m, t in rivals.items() if t is not None}
    if rb is None:
        return (f"The robust invariant method does **not** reach the {bound:g} bound over the band at any sampled move time "
                f"(ZVD: {_fmt(rivals.get('zvd'), f)}, EI: {_fmt(rivals.get('ei'), f)}).")
    if not known or all(rb < t for t in known.values()):
        lead = ", ".join(f"{(t - rb) * 1e3:.0f} ms ({(t - rb) * f:.2f}/f_N) before {m.upper()}" for m, t in known.items())
        return f"The robust invariant method reaches the {bound:g} bound over the band at {_fmt(rb, f)}: {lead or 'ZVD and EI never do'}."
    lag = ", ".join(f"{(rb - t) * 1e3:.0f} ms ({(rb - t) * f:.2f}/f_N) after {m.upper()}" for m, t in known.items() if t <= rb)
    return f"The robust invariant method reaches the {bound:g} bound over the band only at {_fmt(rb, f)}, {lag}." + _why(data, rb)


def _why(data: dict, robust_arrival: float) -> str:
    """The shorter moves at which the robust optimizer was held by its torque-change bound."""
    pts = [p for p in data.get("points", []) if p["move_time_s"] < robust_arrival - 1e-9]
    caps = [p.get("robust_predicted_torque_change") for p in pts]
    if not pts or any(c is None for c in caps):
        return ""
    cap = max(caps)
    held = [p for p in pts if p["robust_predicted_torque_change"] >= 0.999 * cap]
    if not held:
        return ""
    ct = ", ".join(f"{100 * p['methods']['computed_torque']['ratio_worst_band']:.0f} % at n = {p['periods']}"
                   for p in held)
    return (f" Why: at the shorter moves the robust optimizer sits on its torque-change bound (predicted "
            f"{100 * cap:.1f} %, the share of `robust.max_torque_change` it may use) while computed torque's worst "
            f"residual ratio over the band is {ct}: cancelling that over the band needs more torque change than "
            "the bound allows; a larger `robust.max_torque_change` trades torque for a shorter move.")


def frontier_markdown(data: dict) -> str:
    f = data["f_n_hz"]
    bounds = data["bounds"]
    head = "| method | " + " | ".join(f"ratio <= {b:g}: nominal | ratio <= {b:g}: band" for b in bounds) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(bounds))]
    for m, v in data["shortest_arrival_s"].items():
        cells = []
        for b in bounds:
            cells += [_fmt(v[f"{b:g}"]["nominal_s"], f), _fmt(v[f"{b:g}"]["band_s"], f)]
        lines.append(f"| {METHOD_LABEL.get(m, m)} | " + " | ".join(cells) + " |")
    per = ["| n | harmonics k | w_A degree | " + " | ".join(METHOD_LABEL.get(m, m) for m in METHODS) + " |",
           "|" + "---|" * (3 + len(METHODS))]
    for p in data["points"]:
        # (frontier.json written before base_degree: the quintic)
        per.append(f"| {p['periods']} | {', '.join(f'{k:g}' for k in p['harmonics_k'])} | {p.get('base_degree', 5)} | "
                   + " | ".join(
            f"{p['methods'][m]['ratio_nominal']:.2e} / {p['methods'][m]['ratio_worst_band']:.2e}" for m in METHODS) + " |")
    lo, hi = min(data["band_stiffness_scales"]), max(data["band_stiffness_scales"])
    return f"""# invctl move-time frontier: {data['preset']}

f_N = {f:.5f} Hz. Move times T = n/f_N for n in {data['periods']}; every method on the nominal plant and on the
stiffness band {data['band_stiffness_scales']} (payload nominal). Residual ratio = peak residual beam deflection in the
{data['hold_s']:g} s after arrival / peak dynamic beam deflection during the move. Shaped moves arrive later by the
shaper's duration (ZV 0.5/f_N, ZVD and EI 1/f_N): they are plotted and tabulated against the arrival time.
Harmonics must fit the move (k n integral): each move time uses the candidates k in {data['k_candidates']} that fit.
Integration step {data['dt_s']:.2e} s. {len(data['points'])} move times, {data['workers']} worker process(es), {data['wall_s']:.1f} s.

## Shortest arrival time below the bound
(earliest sampled arrival time from which every longer move stays below the bound; band = worst over stiffness x [{lo:g}, {hi:g}])

{chr(10).join(lines)}

{verdict(data, data['bounds'][0])}

![frontier](frontier.png)

## Residual ratio per move time (nominal / worst of band)

{chr(10).join(per)}
"""


def write_frontier(data: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "frontier.json").write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    _fig(data, out / "frontier.png")
    (out / "frontier.md").write_text(frontier_markdown(data))
