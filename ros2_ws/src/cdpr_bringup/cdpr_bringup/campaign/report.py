"""`cdpr campaign report DIR`: summary of a campaign (HTML + PNG + Markdown, like `cdpr report`).

Sections: samples by status; detection-latency CDF per cable (wrap contacts; a missed detection
keeps the CDF below 1); identification confusion matrix (true cable x identified cable, 0 = none);
false alarms on contact-free samples (no cable contact, no push) with the Clopper–Pearson 95 %
interval of the share of samples with a false alarm (scipy.stats.beta); maximum tracking error
and peak force on the arm per controller and management; supervisor interventions; failures
(not run, run errors, missed or wrong detections, false alarms) with their export commands.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import beta

from ..evaluation.report import COLORS, CSS, DPI, _esc, _figure, _png_data_uri
from .sampling import STATUS_OK
from .store import read_results

CONFIDENCE = 0.95
MAX_FAILURES_LISTED = 60


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Exact (Clopper–Pearson) two-sided interval of a binomial proportion k/n."""
    if n == 0:
        return float("nan"), float("nan")
    a = 1.0 - confidence
    low = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return low, high


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def summarize(rows: Sequence[dict]) -> dict[str, Any]:
    """Every number of the report (JSON-friendly)."""
    ok = [r for r in rows if r.get("status") == STATUS_OK]
    contact = [r for r in ok if r.get("collided_cable")]
    free = [r for r in ok if not r.get("collided_cable") and not r.get("push_force_n")]
    alarms = sum(1 for r in free if (r.get("false_alarm_events") or 0) > 0)
    low, high = clopper_pearson(alarms, len(free))
    confusion = np.zeros((9, 9), int)  # [true cable, identified cable]; row 0 unused for contacts
    for r in contact:
        confusion[int(r["collided_cable"]), int(r.get("identified_cable") or 0)] += 1
    groups: dict[str, list[dict]] = {}
    for r in ok:
        groups.setdefault(f"{r['controller']} / {'managed' if r['management'] else 'unmanaged'}", []).append(r)

    def stats(values: list) -> dict[str, float]:
        v = np.array([x for x in values if _finite(x)], float)
        if not v.size:
            return {"n": 0, "median": float("nan"), "p95": float("nan"), "max": float("nan")}
        return {
            "n": int(v.size),
            "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)),
            "max": float(v.max()),
        }

    per_group = {
        g: {
            "samples": len(rs),
            "max_position_error_m": stats([r.get("max_position_error_m") for r in rs]),
            "peak_obstacle_force_n": stats([r.get("peak_obstacle_force_n") for r in rs if r.get("collided_cable")]),
            "supervisor_limited": sum(1 for r in rs if r.get("supervisor_limited")),
            "detected": sum(1 for r in rs if r.get("collided_cable") and r.get("identified_cable")),
            "contacts": sum(1 for r in rs if r.get("collided_cable")),
        }
        for g, rs in sorted(groups.items())
    }
    latencies = [r["detection_latency_s"] for r in contact if _finite(r.get("detection_latency_s"))]
    return {
        "samples": len(rows),
        "status_counts": dict(Counter(r.get("status") for r in rows)),
        "contact_samples": len(contact),
        "contact_free_samples": len(free),
        "detected": sum(1 for r in contact if r.get("identified_cable")),
        "identified_correctly": sum(1 for r in contact if r.get("identified_cable") == r.get("collided_cable")),
        "detection_latency_s": {
            "median": float(np.median(latencies)) if latencies else float("nan"),
            "p95": float(np.percentile(latencies, 95)) if latencies else float("nan"),
        },
        "false_alarm_samples": alarms,
        "false_alarm_rate": alarms / len(free) if free else float("nan"),
        "false_alarm_ci95": [low, high],
        "false_alarm_events": int(sum(r.get("false_alarm_events") or 0 for r in ok)),
        "supervisor_limited": sum(1 for r in ok if r.get("supervisor_limited")),
        "confusion": confusion.tolist(),
        "per_group": per_group,
        "wall_time_s_per_sample": float(
            np.median([r["wall_time_s"] for r in rows if _finite(r.get("wall_time_s"))] or [float("nan")])
        ),
        "cpu_time_s_per_sample": float(
            np.median([r["cpu_time_s"] for r in rows if _finite(r.get("cpu_time_s"))] or [float("nan")])
        ),
    }


def failures(rows: Sequence[dict]) -> list[tuple[int, str]]:
    """(sample, why) of every sample worth a look."""
    out = []
    for r in rows:
        k, status = int(r["sample"]), r.get("status")
        if status != STATUS_OK:
            out.append((k, f"{status}: {r.get('note') or ''}"[:200]))
            continue
        true, found = r.get("collided_cable") or 0, r.get("identified_cable") or 0
        if true and not found:
            out.append((k, f"contact on cable {true} not detected"))
        elif true and found != true:
            out.append((k, f"contact on cable {true} identified as cable {found}"))
        if (r.get("false_alarm_events") or 0) > 0:
            out.append((k, f"{r['false_alarm_events']} false alarm event(s)"))
    return out


def fig_latency_cdf(rows: Sequence[dict]):
    fig, axes = _figure(1, 1, width=7.5, height=4.0)
    ax = axes[0, 0]
    for cable in range(1, 9):
        rs = [r for r in rows if r.get("status") == STATUS_OK and r.get("collided_cable") == cable]
        if not rs:
            continue
        lat = np.sort([r["detection_latency_s"] * 1e3 for r in rs if _finite(r.get("detection_latency_s"))])
        y = np.arange(1, lat.size + 1) / len(rs)
        right = max([r["detection_latency_s"] * 1e3 for r in rows if _finite(r.get("detection_latency_s"))] + [0.0])
        ax.step(
            np.concatenate(([0.0], lat, [right * 1.05])),
            np.concatenate(([0.0], y, y[-1:] if y.size else [0.0])),
            where="post",
            color=COLORS[cable - 1],
            label=f"cable {cable} (n={len(rs)})",
        )
    ax.set_xlabel("detection latency [ms]")
    ax.set_ylabel("share of contacts detected")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return fig


def fig_confusion(confusion: np.ndarray):
    fig, axes = _figure(1, 1, width=5.5, height=4.6)
    ax = axes[0, 0]
    m = confusion[1:, :]
    im = ax.imshow(m, cmap="Blues")
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if m[i, j]:
                ax.text(
                    j,
                    i,
                    str(m[i, j]),
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if m[i, j] > 0.6 * m.max() else "black",
                )
    ax.set_xticks(range(9), ["none"] + [str(c) for c in range(1, 9)])
    ax.set_yticks(range(8), [str(c) for c in range(1, 9)])
    ax.set_xlabel("identified cable")
    ax.set_ylabel("collided cable (ground truth)")
    fig.colorbar(im, ax=ax, shrink=0.8)
    return fig


def fig_per_controller(rows: Sequence[dict]):
    ok = [r for r in rows if r.get("status") == STATUS_OK]
    groups = sorted({(r["controller"], bool(r["management"])) for r in ok})
    labels = [f"{c}\n{'managed' if m else 'unmanaged'}" for c, m in groups]
    fig, axes = _figure(1, 2, width=11.0, height=4.2, sharex=False)
    for ax, key, scale, title, only_contact in (
        (axes[0, 0], "max_position_error_m", 1e3, "max position error [mm]", False),
        (axes[0, 1], "peak_obstacle_force_n", 1.0, "peak force on the arm [N] (contacts)", True),
    ):
        data = [
            [
                r[key] * scale
                for r in ok
                if (r["controller"], bool(r["management"])) == g
                and _finite(r.get(key))
                and (r.get("collided_cable") or not only_contact)
            ]
            or [float("nan")]
            for g in groups
        ]
        ax.boxplot(data, tick_labels=labels, showfliers=True)
        ax.set_title(title, fontsize=10)
        ax.tick_params(axis="x", labelsize=7)
        ax.grid(alpha=0.3, axis="y")
        if key == "max_position_error_m":
            ax.set_yscale("log")
    return fig


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


def _tables(s: dict[str, Any]) -> dict[str, list[list[str]]]:
    lo, hi = s["false_alarm_ci95"]
    overview = [
        ["samples", str(s["samples"])],
        ["by status", ", ".join(f"{k}: {v}" for k, v in sorted(s["status_counts"].items()))],
        ["cable-contact samples (run)", str(s["contact_samples"])],
        ["detected / identified correctly", f"{s['detected']} / {s['identified_correctly']}"],
        [
            "detection latency median / p95 [ms]",
            f"{_fmt(s['detection_latency_s']['median'] * 1e3)} / {_fmt(s['detection_latency_s']['p95'] * 1e3)}",
        ],
        ["contact-free samples (no cable contact, no push)", str(s["contact_free_samples"])],
        [
            "contact-free samples with a false alarm",
            f"{s['false_alarm_samples']} "
            f"(rate {_fmt(s['false_alarm_rate'])}, Clopper–Pearson 95 % [{_fmt(lo)}, {_fmt(hi)}])",
        ],
        ["false-alarm events (all run samples)", str(s["false_alarm_events"])],
        ["samples where the feasibility supervisor limited a release", str(s["supervisor_limited"])],
        ["median wall time per sample [s]", _fmt(s["wall_time_s_per_sample"])],
        ["median CPU time per sample [s]", _fmt(s["cpu_time_s_per_sample"])],
    ]
    groups = [
        [
            "controller / management",
            "samples",
            "max pos. error median [mm]",
            "p95 [mm]",
            "max [mm]",
            "peak arm force median [N]",
            "p95 [N]",
            "contacts detected",
            "supervisor limited",
        ]
    ]
    for g, v in s["per_group"].items():
        e, f = v["max_position_error_m"], v["peak_obstacle_force_n"]
        groups.append(
            [
                g,
                str(v["samples"]),
                _fmt(e["median"] * 1e3),
                _fmt(e["p95"] * 1e3),
                _fmt(e["max"] * 1e3),
                _fmt(f["median"]),
                _fmt(f["p95"]),
                f"{v['detected']}/{v['contacts']}",
                str(v["supervisor_limited"]),
            ]
        )
    conf = [["true \\ identified", "none"] + [str(c) for c in range(1, 9)]]
    conf += [[str(i)] + [str(x) for x in s["confusion"][i]] for i in range(1, 9)]
    return {"Overview": overview, "Per controller": groups, "Identification confusion matrix": conf}


def _html_table(rows: list[list[str]], header: bool) -> str:
    head, body = (rows[0], rows[1:]) if header else (None, rows)
    h = "<tr>" + "".join(f"<th>{_esc(c)}</th>" for c in head) + "</tr>" if head else ""
    return (
        "<table>" + h + "".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in r) + "</tr>" for r in body) + "</table>"
    )


def _md_table(rows: list[list[str]], header: bool) -> str:
    rows = rows if header else [["item", "value"]] + rows
    lines = ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    lines.insert(1, "|" + "---|" * len(rows[0]))
    return "\n".join(lines)


def build_campaign_report(campaign_dir: Path, out: Path | None = None) -> Path:
    """Write report.html, summary.md, summary.json and figures/*.png; returns report.html."""
    import json

    campaign_dir = Path(campaign_dir)
    rows = read_results(campaign_dir).to_pylist()
    out = Path(out) if out else campaign_dir / "report"
    (out / "figures").mkdir(parents=True, exist_ok=True)
    s = summarize(rows)
    figures = {
        "latency_cdf": ("Detection-latency CDF per cable", fig_latency_cdf(rows)),
        "confusion": ("Identification confusion matrix", fig_confusion(np.array(s["confusion"]))),
        "per_controller": ("Tracking error and peak arm force per controller", fig_per_controller(rows)),
    }
    paths = {}
    for name, (_title, fig) in figures.items():
        paths[name] = out / "figures" / f"{name}.png"
        fig.savefig(paths[name], format="png", dpi=DPI)
    tables = _tables(s)
    fails = failures(rows)
    export = lambda k: f"cdpr campaign export {campaign_dir} {k} --out {campaign_dir}/exports/sample-{k:06d}"  # noqa: E731
    fail_rows = [["sample", "why", "reproduce"]] + [
        [str(k), why, export(k) if not why.startswith(("infeasible", "placement")) else "–"]
        for k, why in fails[:MAX_FAILURES_LISTED]
    ]
    (out / "summary.json").write_text(json.dumps(s, indent=1, sort_keys=True, default=float))
    generated = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    md = [f"# Campaign report: {campaign_dir}", "", f"Generated {generated}.", ""]
    for title, table in tables.items():
        md += [f"## {title}", "", _md_table(table, header=title != "Overview"), ""]
    for name, (title, _fig) in figures.items():
        md += [f"![{title}](figures/{name}.png)", ""]
    md += [f"## Failures ({len(fails)})", "", _md_table(fail_rows, header=True) if fails else "none", ""]
    (out / "summary.md").write_text("\n".join(md))
    figs = "".join(
        f'<figure><h3>{_esc(t)}</h3><img src="{_png_data_uri(paths[n])}" alt="{_esc(t)}"></figure>'
        for n, (t, _f) in figures.items()
    )
    sections = "".join(f"<h2>{_esc(t)}</h2>{_html_table(tb, header=t != 'Overview')}" for t, tb in tables.items())
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>CDPR campaign report</title><style>{CSS}</style></head>
<body><h1>CDPR campaign report</h1>
<p class="muted">Generated {_esc(generated)} from {len(rows)} sample(s) in {_esc(campaign_dir)}. False-alarm interval:
Clopper–Pearson (exact binomial) 95 % on the share of contact-free samples with at least one false alarm.</p>
{sections}<h2>Figures</h2>{figs}
<h2>Failures ({len(fails)})</h2>{_html_table(fail_rows, header=True) if fails else "<p>none</p>"}
</body></html>
"""
    html = out / "report.html"
    html.write_text(doc, encoding="utf-8")
    return html
