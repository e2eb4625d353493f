"""The experiment's report: one Markdown file and one self-contained HTML file, same content.

The report is built as a list of blocks (headings, paragraphs, tables, figures) and written
twice: ``report.md`` with the PNGs beside it in ``figures/``, and ``report.html`` with the
same PNGs embedded (base64), so the HTML file alone carries everything.  It states the
rules before the numbers (what is a calibration input, when a claim holds, the walking
criterion of the limit searches, the readings of the walking quality) and ends with the
digest of every run.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import platform
import statistics
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from replay.experiment import claims as C
from replay.experiment.claims import CLAIMS, THESIS_P, Verdict, final_q, judge
from replay.experiment.figures import FIGURES, draw_all
from replay.experiment.plan import (
    DEVELOPMENT_SEEDS,
    LIMITS,
    TERRAINS,
    WALKS_M_MIN,
    WALKS_MAX_FALLS,
    Results,
)
from replay.experiment.stats import fraction, mean_ci
from replay.experiment.tasks import SAMPLING_PHASES, Outcome

__all__ = ["QUOTES", "Report", "build", "write"]

#: the thesis's lines on how the behaviour data and the walking quality were taken
QUOTES = (
    "\"Each step in the plots (i.e. time increment), represents a different phase for a leg "
    "of the robot.\" (6.2.1, on figure 6.2-b)",
    "\"Each step in the plot (i.e. time increment) represents a phase delay in the plot.\" "
    "(6.2.1, on figure 6.2-c)",
    "\"100% walking quality is achieved if no Stand, Balance, Leg Down or Protect behaviours "
    "are activated for all four legs … P(%) = Σ(Forward and Backward Behaviours) / Σ(all "
    "behaviours)\" (6.2.2)",
    "\"Table 6.2 gives the 'walking quality' percentages of the robot for 100 walking "
    "cycles\" (6.2.2)",
)


@dataclass(frozen=True)
class Block:
    kind: str  #: "h1" "h2" "p" "table" "figure" "code" "list"
    text: str = ""
    rows: tuple[tuple[str, ...], ...] = ()  #: table rows, the first is the header


@dataclass
class Report:
    blocks: list[Block]
    figures: dict[str, Path]
    verdicts: list[Verdict]
    digest: str  #: SHA-256 over every run's digest, in the report's fixed order
    outcomes: list[Outcome]


def _h1(t: str) -> Block:
    return Block("h1", t)


def _h2(t: str) -> Block:
    return Block("h2", t)


def _p(t: str) -> Block:
    return Block("p", t)


def _table(*rows: tuple[str, ...]) -> Block:
    return Block("table", rows=tuple(rows))


def _fig(name: str) -> Block:
    return Block("figure", name, ())


def _ci(values: list[float], scale: float = 100.0, digits: int = 1, unit: str = "") -> str:
    return mean_ci(values).format(scale, digits, unit)


def _revision() -> str:
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _quality_section(r: Results) -> list[Block]:
    head = ("terrain (P, %)", "thesis", "per tick", "per step, assist first",
            *(f"sampled at φ = {ph}" for ph in SAMPLING_PHASES))
    rows = [head]
    for t in TERRAINS:
        w = r.walks[t]
        rows.append((t, f"{100 * THESIS_P[t]:.0f} %", _ci([o.quality_tick for o in w]),
                     _ci([o.quality_priority for o in w]),
                     *(_ci([o.quality_sampled[k] for o in w])
                       for k in range(len(SAMPLING_PHASES)))))

    def order(g: Callable[[Outcome], float]) -> str:
        inc = fraction([g(c) > g(u) for c, u in zip(r.walks["incline"], r.walks["uneven"],
                                                      strict=True)])
        full = fraction([
            g(f) > g(d) > g(c) > g(u)
            for f, d, c, u in zip(*(r.walks[t] for t in TERRAINS), strict=True)
        ])
        return f"incline > uneven on {inc.format()}; flat > decline > incline > uneven on " \
               f"{full.format()}"

    def tick(o: Outcome) -> float:
        return o.quality_tick

    def prio(o: Outcome) -> float:
        return o.quality_priority

    orders = [("per tick", order(tick)), ("per step, assist first", order(prio))]
    for k, ph in enumerate(SAMPLING_PHASES):
        def sam(o: Outcome, k: int = k) -> float:
            return o.quality_sampled[k]
        orders.append((f"sampled at φ = {ph}", order(sam)))
    return [
        _h2("Walking quality under each reading of the thesis"),
        _p("The thesis's lines on the data its P was taken from:"),
        Block("list", "\n".join(QUOTES)),
        _p("So P can be read per tick (every 5 ms sample of every leg, the controller's and "
           "the learner's figure), or per phase step, one value per leg per CPP cycle: the "
           "assisting behaviour if one ran in the step, or the code the leg shows at one "
           "instant φ of the step (the thesis does not record when in the step it sampled). "
           "The per-tick reading is the headline figure everywhere in this report because it "
           "is the only one that does not depend on an unrecorded instant; it was fixed as "
           "the suite's reading before this report existed, and the others are shown beside "
           "it, not chosen among."),
        _table(*rows),
        _fig("table-6-2-quality.png"),
        _fig("quality-sampling-instant.png"),
        _p("Late in a step the legs have finished their unit and stand waiting for the next "
           "PSS, so the sampled P falls with φ; early in the step every leg has just started "
           "its Forward or Backward. The terrain order under each reading:"),
        _table(("reading", "order, fraction of seeds [95 % interval]"), *orders),
    ]


def _learning_section(r: Results) -> list[Block]:
    rows: list[tuple[str, ...]] = [("terrain", "learned WCI (ms)", "on 495 ms",
                                    "max Q(IW, a) at the end", "cycles IW (%)")]
    for t in TERRAINS:
        ls = r.learn[t]
        rows.append((t, _ci([float(o.wci_ms) for o in ls], 1.0, 0),
                     f"{sum(o.wci_ms == 495 for o in ls)}/{len(ls)}",
                     _ci([final_q(o) for o in ls], 1.0, 2), _ci([o.iw_fraction for o in ls])))
    speed: list[tuple[str, ...]] = [("learner", "settles for good after: mean [95 %] steps",
                                     "median (min–max)", "settled by step 300",
                                     "learned WCI (ms)")]
    for name, ls in r.learners.items():
        st = [float(o.settle_step or 0) for o in ls]
        speed.append((name, _ci(st, 1.0, 0),
                      f"{statistics.median(st):.0f} ({min(st):.0f}–{max(st):.0f})",
                      fraction([s <= 300 for s in st]).format(),
                      _ci([float(o.wci_ms) for o in ls], 1.0, 0)))
    return [
        _h2("Learning (6.3)"),
        _p(f"The thesis's 2000-step one-step Sarsa (α 0.05, γ 0.1, ε 0.3) on each terrain, "
           f"{r.plan.learn_steps} steps here."),
        _table(*rows),
        *(_fig(f"fig-6-4{k}-learning-{t}.png") for t, k in zip(TERRAINS, "abcd", strict=True)),
        _h2("Learning speed: one-step Sarsa, Sarsa(λ) and refinement"),
        _p("Learning speed is the step after which the greedy IW interval never changes again "
           "(looked up on the grid in force, which refinement moves), beside the thesis's "
           f"\"about 200 learning steps\", on flat ground, over the first "
           f"{min(r.plan.learner_seeds, len(r.seeds))} seeds (each learner on the same "
           "seeds)."),
        _table(*speed),
        _fig("learning-speed.png"),
        _p("With γ = 0.1 a Sarsa(λ) trace decays by γλ per step: at λ = 0.9 by 0.09, so a "
           "reward reaches the pair one step back with 9 % of its weight and two steps back "
           "with under 1 %. Even λ = 1 decays by 0.1. With the thesis's small discount, "
           "Sarsa(λ) is one-step Sarsa plus a trace of the last pair; λ cannot speed learning "
           "much, whatever its value, and the table shows it. Refinement changes the grid "
           "itself (half the spacing every 200 steps), so its greedy interval keeps moving by "
           "design until the finest grid is reached."),
    ]


def build(r: Results, folder: Path) -> Report:
    """Draw the figures into ``folder / "figures"`` and lay out the report."""
    figs = draw_all(r, folder / "figures")
    verdicts = judge(CLAIMS, r)
    outs = r.all_outcomes()
    digest = hashlib.sha256("".join(o.digest for o in outs).encode()).hexdigest()
    seeds = r.seeds
    n_hold = sum(v.word == "holds" for v in verdicts)
    summary = _table(
        ("observation", "thesis", "ours (mean [95 % interval] over seeds)", "holds on",
         "verdict", "source", "why it differs"),
        *((f"{v.claim.key} ({v.claim.section})", v.claim.thesis, v.ours, v.seeds.format(),
           v.word, v.claim.source,
           (v.claim.why or "(no cause recorded)") if v.word != "holds" else "")
          for v in verdicts),
    )
    plan = r.plan
    blocks = [
        _h1("Thesis chapter 6, reproduced on the kinematic stub"),
        _p((f"{len(seeds)} verification seeds ({seeds[0]}–{seeds[-1]}); the constants were "
            f"developed on seeds {DEVELOPMENT_SEEDS[0]}–{DEVELOPMENT_SEEDS[-1]}, which no "
            f"figure here uses." if seeds[0] not in DEVELOPMENT_SEEDS else
            f"**{len(seeds)} development seeds ({seeds[0]}–{seeds[-1]})**: the constants "
            f"were tuned on these seeds, so this report is not evidence.")
           + f" {len(outs)} runs on {r.where} in {r.wall_s:.0f} s; fourphase "
           f"{_revision()}, Python {platform.python_version()}. Digest of all runs: "
           f"`{digest[:16]}`." + (" **Quick run** (short runs, few seeds: the figures "
                                  "are not the thesis's lengths)." if plan.quick else "")),
        _p(f"Per seed: the four terrains for {plan.walk_cycles} cycles at 500 ms, flat ground "
           f"for {plan.corr_cycles} cycles (correlations), Sarsa for {plan.learn_steps} steps "
           f"on each terrain, flat ground at {', '.join(map(str, plan.sweep_ms))} ms, and "
           f"three limit searches ({plan.bisection_steps} bisection steps of "
           f"{plan.limit_cycles} cycles)."),
        _h2("How to read it"),
        Block("list", "\n".join((
            "A **calibration input** is a thesis figure a constant of the model or the "
            "controller was fitted to: agreement there is by construction, not evidence. "
            "A **result** came out of the model.",
            "An observation **holds** on ≥ 80 % of the seeds, **differs** on ≤ 20 %, is "
            "**mixed** between (Wilson 95 % interval of the fraction). \"Approximately a to "
            "b\" is read as [0.9a, 1.1b], \"approximately x\" as x ± 15 %; table 6.2 within "
            "± 5 points; a limit within ± 10 %; \"about 200 steps\" within 133–300.",
            f"Limit searches: a terrain is walked when the robot advances at ≥ {WALKS_M_MIN} "
            f"m/min (a tenth of the thesis's 6–7 m/min on flat ground) and falls at most "
            f"{WALKS_MAX_FALLS} time over the run; fixed before any search ran. The bisection "
            "assumes that what is walked at one value is walked at every lower one; near the "
            "limits progress is not monotone (falls come and go), so a bracket is one crossing "
            "of possibly several (results.json lists every probe).",
            "Means are over seeds with Student's t 95 % interval."))),
        _h2(f"The thesis beside ours ({n_hold} of {len(verdicts)} hold)"),
        summary,
        _h2("Documented deviation: the incline is not walked better than uneven ground"),
        _p("Table 6.2 ranks the 3.5° incline (79 %) above the 31 mm uneven ground (71 %). "
           "The stub does not, and by the owner's decision it is not made to: no constant, "
           "floor or metric was tuned toward the order. Uphill, the back legs carry most of "
           "the weight, stall by the stall rule and stand (Stand), and their swings leave the "
           "COG outside the other three feet so the body tips back onto the 5° switch "
           "(Balance); whatever spares one feeds the other. The modelled uneven floor is "
           "easier than the thesis's: Balance and LegDown recover a foot on a 31 mm object "
           "within a few ticks. `studies/terrain_order.py` found no configuration of 16 "
           "constants that gives the order and keeps the rest of chapter 6 "
           "(docs/kinematic-model.md)."),
        *_quality_section(r),
        _h2("Behaviour plots, autocorrelation, cross-correlation (6.2)"),
        *(_fig(f) for f in ("fig-6-2a-flat.png", "fig-6-3a-decline.png",
                            "fig-6-3b-incline.png", "fig-6-3c-uneven.png",
                            "fig-6-2b-autocorrelation.png", "fig-6-2c-cross-correlation.png")),
        _h2("Speeds"),
        _table(("terrain", "speed (m/min)", "falls per run", "Stand", "Balance", "LegDown",
                "Protect"),
               *((t, _ci(C.speeds(r, t), 1.0, 2), _ci([float(o.falls) for o in r.walks[t]],
                                                       1.0, 1),
                  *(_ci(C.shares(r, t, c)) + " %" for c in (5, 6, 7, 8))) for t in TERRAINS)),
        _fig("speeds.png"),
        _h2("Limits"),
        _table(("limit", "thesis", "ours", "searched", "walked at the top"),
               *((lim.name, f"{lim.thesis:g} {lim.unit}",
                  _ci([b.estimate for b in r.limits[lim.name]], 1.0, 2, lim.unit),
                  f"{lim.lo:g}–{lim.hi:g} {lim.unit}",
                  f"{sum(b.top_walked for b in r.limits[lim.name])}/{len(seeds)}")
                 for lim in LIMITS)),
        _fig("limits.png"),
        _h2("The interval trade-off"),
        _table(("WCI (ms)", "P per tick (%)", "Stand (%)",
                "assists: Balance, LegDown, Protect (%)", "cycles IW (%)"),
               *((str(w), _ci([o.quality_tick for o in os_]), _ci([o.share(5) for o in os_]),
                  _ci([o.share(6, 7, 8) for o in os_]), _ci([o.iw_fraction for o in os_]))
                 for w, os_ in r.sweep.items())),
        _fig("interval-trade-off.png"),
        *_learning_section(r),
        _h2("Every run and its digest"),
        _p("RunResult.digest (SHA-256 of the codes, firings, distance, falls, Q table and "
           "cycle states): the same task gives the same digest wherever it ran."),
        _table(("run", "digest"), *((o.task.describe(), f"`{o.digest[:16]}`") for o in outs)),
    ]
    return Report(blocks, figs, verdicts, digest, outs)


def _md(b: Block) -> str:
    if b.kind == "h1":
        return f"# {b.text}\n"
    if b.kind == "h2":
        return f"## {b.text}\n"
    if b.kind == "p":
        return b.text + "\n"
    if b.kind == "list":
        return "\n".join(f"- {line}" for line in b.text.split("\n")) + "\n"
    if b.kind == "figure":
        return f"![{FIGURES[b.text]}](figures/{b.text})\n\n*{FIGURES[b.text]}*\n"
    head, *body = b.rows

    def row(cells: tuple[str, ...]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"
    return "\n".join([row(head), "|" + "---|" * len(head), *(row(r) for r in body)]) + "\n"


def _inline(text: str) -> str:
    """Escape, then render ``code`` and **bold**."""
    out = html.escape(text)
    parts = out.split("`")
    out = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    parts = out.split("**")
    return "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))


def _html(b: Block, figs: dict[str, Path]) -> str:
    if b.kind in ("h1", "h2"):
        return f"<{b.kind}>{_inline(b.text)}</{b.kind}>"
    if b.kind == "p":
        return f"<p>{_inline(b.text)}</p>"
    if b.kind == "list":
        return "<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in b.text.split("\n")) + "</ul>"
    if b.kind == "figure":
        data = base64.b64encode(figs[b.text].read_bytes()).decode()
        cap = html.escape(FIGURES[b.text])
        return (f'<figure><img alt="{cap}" src="data:image/png;base64,{data}">'
                f"<figcaption>{cap}</figcaption></figure>")
    head, *body = b.rows
    th = "".join(f"<th>{_inline(c)}</th>" for c in head)
    trs = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse;font-size:85%;margin:1em 0}"
        "td,th{border:1px solid #bbb;padding:3px 6px;vertical-align:top}"
        "th{background:#eee}img{max-width:100%}figcaption{font-style:italic}")


def _figures_json(o: Outcome) -> dict[str, object]:
    t = o.task
    return {
        "group": t.group, "terrain": t.terrain, "seed": t.seed, "cycles": t.cycles,
        "wci_ms": t.wci_ms, "learn": t.learn, "learner": dict(t.learner), "label": t.label,
        "digest": o.digest, "ticks": o.n_ticks, "distance_m": o.distance_m,
        "speed_m_min": o.speed_m_min, "falls": o.falls, "learned_wci_ms": o.wci_ms,
        "quality_tick": o.quality_tick, "quality_priority": o.quality_priority,
        "quality_sampled": dict(zip(map(str, SAMPLING_PHASES), o.quality_sampled, strict=True)),
        "shares": dict(zip(("none", "B1", "B2", "B3", "Forward", "Stand", "Balance",
                            "LegDown", "Protect"), o.shares, strict=True)),
        "iw_fraction": o.iw_fraction, "settle_step": o.settle_step,
    }


def write(report: Report, folder: Path) -> tuple[Path, Path]:
    """``report.md`` (figures beside it), the self-contained ``report.html``, and
    ``results.json`` (every run's figures and digest, every verdict)."""
    (folder / "results.json").write_text(json.dumps({
        "digest": report.digest,
        "verdicts": [{"claim": v.claim.key, "verdict": v.word, "seeds_holding": v.seeds.k,
                      "seeds": v.seeds.n, "ours": v.ours, "source": v.claim.source}
                     for v in report.verdicts],
        "runs": [_figures_json(o) for o in report.outcomes],
    }, indent=1, ensure_ascii=False), encoding="utf-8")
    md = folder / "report.md"
    md.write_text("\n".join(_md(b) for b in report.blocks), encoding="utf-8")
    page = folder / "report.html"
    body = "\n".join(_html(b, report.figures) for b in report.blocks)
    page.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>fourphase: thesis "
                    f"chapter 6</title><style>{_CSS}</style></head><body>{body}</body></html>",
                    encoding="utf-8")
    return md, page
