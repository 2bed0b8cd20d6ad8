"""Reports: the study report (``DIR/report.md`` and ``DIR/report.html``): every figure, and a table that puts
each of the paper's claims beside this study's numbers with a verdict (agrees / partly / disagrees).

Verdict rules are written out beside each claim so that a reader can check them; none is tuned to pass.
"""

from __future__ import annotations

import html
import math
from contextlib import nullcontext
from pathlib import Path

from pursuit.config import to_dict
from pursuit.reports.artifacts import LABELS, Figure, MissingArtifact, csv_only, load_runs
from pursuit.reports.figures import FIGURES

ALPHA = 0.05


def _fmt(x: float, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g}" if abs(x) < 1e-2 and x != 0 else f"{x:.{digits}f}"


def _row(claim, paper, ours, verdict, rule) -> dict:
    return {"claim": claim, "paper": paper, "ours": ours, "verdict": verdict, "rule": rule}


INCONCLUSIVE = "inconclusive"
BEYOND = " (each comparison beyond its standard error, else inconclusive)"


def _less(n: dict, a: str, b: str) -> bool | None:
    """Whether ``n[a] < n[b]`` by more than their combined standard error (``n[a + '_sem']``, ...); None when the
    difference is within it, or within round-off (1e-6 relative) where no standard error is given, or when a
    standard error is NaN (one trial: nothing to compare against)."""
    x, y = n[a], n[b]
    sx, sy = n.get(f"{a}_sem", 0.0), n.get(f"{b}_sem", 0.0)
    if not (math.isfinite(sx) and math.isfinite(sy)):
        return None
    if abs(x - y) <= max(math.hypot(sx, sy), 1e-6 * max(abs(x), abs(y))):
        return None
    return x < y


def _verdict(agree: list[bool | None], partly: list[bool | None] = ()) -> str:
    """'agrees' if every comparison in ``agree`` holds, 'partly' if those in ``partly`` do, else 'disagrees';
    'inconclusive' when a comparison the verdict rests on is within its uncertainty."""
    if all(c is True for c in agree):
        return "agrees"
    if None in agree and not any(c is False for c in agree):
        return INCONCLUSIVE
    if partly and all(c is True for c in partly):
        return "partly"
    return INCONCLUSIVE if None in agree or None in partly else "disagrees"


def _curve_claims(n: dict) -> list[dict]:
    arch = "predictive"
    key = {c: f"{arch}/{c}/final" for c in ("vision_proprio", "vision", "proprio")}
    vp, v, p = (n.get(k) for k in key.values())
    still, start = n.get(f"{arch}/still_eye"), n.get(f"{arch}/vision_proprio/start")
    if None in (vp, v, p):
        return []
    below_v, below_p = _less(n, key["vision_proprio"], key["vision"]), _less(n, key["vision_proprio"], key["proprio"])
    below_still = _less(n, key["vision_proprio"], f"{arch}/still_eye")
    below_start = _less(n, key["vision_proprio"], f"{arch}/vision_proprio/start")
    return [
        _row("Fig. 6: in steady state V+P tracks better than V or P alone", "V+P < V, P (qualitative)",
             f"V+P {_fmt(vp)}, V {_fmt(v)}, P {_fmt(p)} deg/sample",
             _verdict([below_v, below_p], [below_v or below_p]), "agrees: V+P below both; partly: below one" + BEYOND),
        _row("Fig. 6: the learned controller tracks the hand (RMSE falls with training)",
             "RMSE falls from the untrained level to a low steady state",
             f"V+P {_fmt(start)} → {_fmt(vp)} (most probable action: "
             f"{_fmt(n.get('predictive/vision_proprio_greedy/final'))}); eye held still {_fmt(still)}",
             _verdict([below_still], [below_start]),
             "agrees: below the still eye; partly: below the untrained model only" + BEYOND),
    ]


PAPER_ABLATION = {("no_prediction", "vision_proprio"): "p = 0.627, d = −0.09",
                  ("no_prediction", "vision"): "p = 0.440, d = 0.16",
                  ("no_prediction", "proprio"): "p = 6.2e-10, d = 4.23",
                  ("sparse_coding", "vision_proprio"): "p = 0.073, d = 0.65",
                  ("sparse_coding", "vision"): "p = 0.149, d = −0.46",
                  ("sparse_coding", "proprio"): "p = 5.9e-15, d = 4.76"}


def _ablation_claims(n: dict) -> list[dict]:
    rows = []
    for s in n["stats"]:
        arch, cond = s["architecture"], s["condition"]
        ours = (f"Δ = {_fmt(s['mean_difference'])}, t = {_fmt(s['t'])}, p = {_fmt(s['p'])}, "
                f"d = {_fmt(s['cohens_d'])} (n = {s['n']})")
        if cond == "proprio":
            rows.append(_row(f"Fig. 12: with proprioception only, prediction beats {arch}",
                             PAPER_ABLATION.get((arch, cond), ""), ours,
                             "agrees" if s["p"] < ALPHA and s["mean_difference"] > 0 else
                             "partly" if s["mean_difference"] > 0 else "disagrees",
                             "agrees: predictive significantly better (p < 0.05); partly: better, not significant"))
        else:
            rows.append(_row(f"Fig. 12: with {LABELS[cond]}, {arch} ≈ predictive", PAPER_ABLATION.get((arch, cond), ""),
                             ours, "agrees" if s["p"] >= ALPHA else "disagrees",
                             "agrees: no significant difference (p ≥ 0.05)"))
    return rows


def _tuning_claims(n: dict) -> list[dict]:
    if "predictive/velocity_variance" not in n or "no_prediction/velocity_variance" not in n:
        return []
    a, b = n["predictive/velocity_variance"], n["no_prediction/velocity_variance"]
    c, d = n["predictive/orientation_kl"], n["no_prediction/orientation_kl"]
    return [
        _row("Fig. 5: prediction narrows the preferred velocities of stage 2", "variance 0.3660 vs 0.4286",
             f"{_fmt(a)} vs {_fmt(b)} (deg/sample)²",
             _verdict([_less(n, "predictive/velocity_variance", "no_prediction/velocity_variance")]),
             "agrees: lower with prediction (beyond round-off)"),
        _row("Fig. 5: orientations closer to uniform with prediction", "KL 0.0113 vs 0.0397", f"{_fmt(c)} vs {_fmt(d)}",
             _verdict([_less(n, "predictive/orientation_kl", "no_prediction/orientation_kl")]),
             "agrees: lower KL with prediction (beyond round-off)"),
    ]


def _prediction_claims(n: dict) -> list[dict]:
    rf, rc = n.get("spearman_fine"), n.get("spearman_coarse")
    ok = [r is not None and r < 0 for r in (rf, rc)]
    return [_row("Fig. 4C,D: higher spatial frequency → lower prediction accuracy", "negative relation, both scales",
                 f"Spearman ρ fine {_fmt(rf)}, coarse {_fmt(rc)}; mean cos {_fmt(n.get('mean_cos_fine'))} / "
                 f"{_fmt(n.get('mean_cos_coarse'))} (identity {_fmt(n.get('mean_cos_identity_fine'))} / "
                 f"{_fmt(n.get('mean_cos_identity_coarse'))})",
                 "agrees" if all(ok) else ("partly" if any(ok) else "disagrees"), "agrees: ρ < 0 at both scales"),
            _row("Fig. 4: the predictor predicts the visual consequences of self-motion",
                 "implied: p̂ closer to p(t) than p(t−1) is", ", ".join(
                     f"{s} gain {_fmt(n.get(f'mean_cos_{s}', math.nan) - n.get(f'mean_cos_identity_{s}', math.nan))}"
                     for s in ("fine", "coarse")) + " (mean cos(p̂, p) − cos(p(t−1), p))",
                 "agrees" if all(n.get(f"mean_cos_{s}", 0) > n.get(f"mean_cos_identity_{s}", 1) + 0.01
                                 for s in ("fine", "coarse")) else "disagrees",
                 "agrees: above the identity predictor by > 0.01 at both scales")]


def _frequency_claims(n: dict) -> list[dict]:
    hi = f"{max(float(k.split('/')[1]) for k in n if k.endswith('/gain')):g}"
    g_vp, g_v, g_p = (n[f"{c}/{hi}/gain"] for c in ("vision_proprio", "vision", "proprio"))
    ph_vp, ph_v = n[f"vision_proprio/{hi}/phase_deg"], n[f"vision/{hi}/phase_deg"]
    gain_above = _less(n, f"vision/{hi}/gain", f"vision_proprio/{hi}/gain")
    lag_less = _less(n, f"vision/{hi}/phase_deg", f"vision_proprio/{hi}/phase_deg")
    p_below = _less(n, f"proprio/{hi}/gain", f"vision_proprio/{hi}/gain")
    one_trial = " (one trial: no uncertainty, so inconclusive)" if not math.isfinite(n.get(f"vision/{hi}/gain_sem", 0)) \
        else ""
    return [
        _row(f"Fig. 9A: higher gain with proprioception at high frequency ({hi} Hz)", "gain V+P > V",
             f"V+P {_fmt(g_vp)}, V {_fmt(g_v)}{one_trial}", _verdict([gain_above]), "agrees: V+P > V" + BEYOND),
        _row(f"Fig. 9B: less phase lag with proprioception ({hi} Hz)", "phase V+P > V (less negative)",
             f"V+P {_fmt(ph_vp)}°, V {_fmt(ph_v)}°{one_trial}", _verdict([lag_less]), "agrees: V+P > V" + BEYOND),
        _row("Fig. 8C: proprioception alone drives pursuit at a lower gain", "0 < gain P < gain V+P",
             f"P {_fmt(g_p)}, V+P {_fmt(g_vp)} at {hi} Hz{one_trial}", _verdict([g_p > 0.1, p_below]),
             "agrees: 0.1 < P < V+P" + BEYOND),
    ]


def _heatmap_claims(n: dict) -> list[dict]:
    s_vp, s_v, s_p = (n[f"{c}/spread_m"] for c in ("vision_proprio", "vision", "proprio"))
    above_vp, above_v = _less(n, "vision_proprio/spread_m", "proprio/spread_m"), _less(n, "vision/spread_m",
                                                                                       "proprio/spread_m")
    return [_row("Fig. 10: the gaze spreads more over the hand with proprioception only", "spread P > V+P, V",
                 f"median distance V+P {_fmt(s_vp * 100)} cm, V {_fmt(s_v * 100)} cm, P {_fmt(s_p * 100)} cm",
                 _verdict([above_vp, above_v], [above_vp or above_v]),
                 "agrees: P largest; partly: larger than one (beyond round-off)")]


def _appearance_claims(n: dict) -> list[dict]:
    keys = "predictive/vision_proprio/on_hand", "predictive/vision/on_hand"
    a, b = (n.get(k) for k in keys)
    if a is None or b is None:
        return []
    return [_row("Appearance: with the wrist moving, vision alone drifts off the hand sooner than V+P",
                 "qualitative (video)", f"time on hand V+P {_fmt(a)}, V {_fmt(b)}",
                 _verdict([_less(n, keys[1], keys[0])]), "agrees: V+P on the hand longer" + BEYOND)]


CLAIMS = {"curves": _curve_claims, "ablation": _ablation_claims, "tuning": _tuning_claims,
          "prediction": _prediction_claims, "frequency": _frequency_claims, "heatmaps": _heatmap_claims,
          "appearance": _appearance_claims}


def claims(figs: dict[str, Figure]) -> list[dict]:
    """Rows (claim, paper, ours, verdict, rule) for every figure that was drawn."""
    return [row for name, rule in CLAIMS.items() if name in figs for row in rule(figs[name].numbers)]


# Figures drawn by one function get one caption each (the function's docstring describes them together).
CAPTIONS = {
    "fig8_frequency_traces": "Fig. 8: eye and target pan velocity at each test frequency, per condition (first "
                             "predictive run).",
    "fig9_frequency_response": "Fig. 9: velocity gain (A) and phase (B) against frequency per condition, mean ± s.e.m. "
                               "over predictive trials; dotted and dash-dotted lines: the phase of a pure 150 ms and "
                               "30 ms delay (human eye-alone and hand tracking, Gauthier et al. 1988).",
}


def scale_statement(study) -> str:
    """The report's first line: this study's scale against the paper's, so that a small study's verdicts are
    read as what they are."""
    paper = type(study)()  # the defaults are the paper's protocol
    text = (f"Scale: {study.iterations:,} training iterations per run ({study.iterations / paper.iterations:.1%} of "
            f"the paper's {paper.iterations:,}), {study.trials} trial(s) per architecture (paper: {paper.trials}), "
            f"final test {study.final.n_trajectories} × {study.final.length_it:,} iterations (paper: "
            f"{paper.final.n_trajectories} × {paper.final.length_it:,}).")
    reduced = (study.iterations < paper.iterations or study.trials < paper.trials
               or study.final.n_trajectories < paper.final.n_trajectories)
    return text + (" This is a reduced study: its verdicts describe this study, not a reproduction of the paper's "
                   "results." if reduced else "")


def write_report(out: str | Path, study, specs, figures: bool = True) -> Path:
    """Draw every figure into ``out/figures`` and write ``report.md`` and ``report.html``; returns the .md path.
    With ``figures`` false, the claims table and the CSVs are written and no image is drawn; the report links the
    images already in ``out/figures``."""
    out = Path(out)
    runs = load_runs([out / "runs" / s.run_id for s in specs])
    fig_dir = out / "figures"
    figs, missing = {}, {}
    with nullcontext() if figures else csv_only():
        for name, fn in FIGURES.items():
            try:
                figs[name] = fn(runs, fig_dir)
            except MissingArtifact as err:
                missing[name] = str(err)
    table = claims(figs)
    blocks: list[tuple] = [("h1", "pursuit study report"),
                           ("p", scale_statement(study)),
                           ("p", f"{len(runs)} runs (architecture-trial-config hash): "
                                 + ", ".join(f"{r.run_dir.name} ({r.final_iteration:,} it)" for r in runs) + "."),
                           ("p", "Study settings: " + ", ".join(f"{k} = {v}" for k, v in to_dict(study).items()
                                                                if not isinstance(v, dict)) + "."),
                           ("h2", "Claims"),
                           ("table", ["claim", "paper", "this study", "verdict", "rule"],
                            [[r["claim"], r["paper"], r["ours"], r["verdict"], r["rule"]] for r in table]),
                           ("h2", "Figures")]
    for name, fig in figs.items():
        doc = " ".join((FIGURES[name].__doc__ or "").split("\n\n")[0].split())
        for path in fig.paths:
            if path.suffix in (".png", ".gif") and path.exists():
                blocks.append(("img", path.relative_to(out).as_posix(), f"{path.stem}: {CAPTIONS.get(path.stem, doc)}"))
    for name, why in missing.items():
        blocks.append(("p", f"Figure {name} not drawn: {why}"))
    md_path = out / "report.md"
    md_path.write_text(_markdown(blocks))
    (out / "report.html").write_text(_html(blocks))
    return md_path


def _markdown(blocks) -> str:
    lines = []
    for kind, *rest in blocks:
        if kind in ("h1", "h2"):
            lines += [("# " if kind == "h1" else "## ") + rest[0], ""]
        elif kind == "p":
            lines += [rest[0], ""]
        elif kind == "img":
            lines += [f"![{rest[1]}]({rest[0]})", "", f"*{rest[1]}*", ""]
        elif kind == "table":
            header, rows = rest
            lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(str(c).replace("|", "/") for c in row) + " |" for row in rows] + [""]
    return "\n".join(lines)


def _html(blocks) -> str:
    e = html.escape
    parts = ["<!doctype html><meta charset='utf-8'><title>pursuit study report</title>",
             "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:4px;font-size:13px}img{max-width:100%}</style>"]
    for kind, *rest in blocks:
        if kind in ("h1", "h2"):
            parts.append(f"<{kind}>{e(rest[0])}</{kind}>")
        elif kind == "p":
            parts.append(f"<p>{e(rest[0])}</p>")
        elif kind == "img":
            parts.append(f"<figure><img src='{e(rest[0])}'><figcaption>{e(rest[1])}</figcaption></figure>")
        elif kind == "table":
            header, rows = rest
            parts.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in header) + "</tr>")
            parts += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>" for row in rows]
            parts.append("</table>")
    return "\n".join(parts)
