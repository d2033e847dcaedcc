"""The self-contained HTML page of a report: the figures embedded, the statistics as tables."""
from __future__ import annotations

import base64
import html
import json
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from holopose.report.stats import _AXES, _LABELS
from holopose.report.text import _fmt, _frame_list, _percent


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _html_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{_esc(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_esc(c)}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _stats_tables(stats: Mapping[str, Any]) -> str:
    n = stats["n_frames"]
    dec = stats["n_decoded"]
    counts = [("frames", n), ("decoded", f"{dec} ({_percent(dec, n)})"),
              ("undecoded",
               f"{stats['n_undecoded']}: {_frame_list(stats['undecoded_frames'], 50)}"),
              ("outliers" if stats["kind"] == "truth" else "jumps",
               f"{stats['n_outliers']}: {_frame_list(stats['outlier_frames'], 50)}"),
              ("outlier rule", stats["outlier_rule"])]
    if stats["kind"] == "truth":
        if stats["unmatched_frames"]:
            counts.append(("pose frames without truth",
                           _frame_list(stats["unmatched_frames"], 50)))
        if stats["n_truth_only"]:
            counts.append(("truth frames without pose", stats["n_truth_only"]))
    out = [_html_table(("quantity", "value"), counts)]
    rows = []
    for axis, a in stats["axes"].items():
        d = _AXES[axis][2]
        if stats["kind"] == "truth":
            rows.append((_LABELS[axis], a["unit"], f"{a['n']} / {a['n_total']}",
                         _fmt(a["mae"], d), _fmt(a["rms"], d), _fmt(a["median"], d),
                         _fmt(a["mean"], d), _fmt(a["max_abs"], d), f"{a['threshold']:g}",
                         f"{a['n_outliers']}: {_frame_list(a['outlier_frames'], 20)}"))
        else:
            rows.append((_LABELS[axis], a["unit"], f"{a['n']} / {a['n_total']}",
                         _fmt(a["jitter"], d), f"{a['threshold']:g}",
                         f"{a['n_outliers']}: {_frame_list(a['outlier_frames'], 20)}"))
    if stats["kind"] == "truth":
        header = ("axis", "unit", "decoded / total", "MAE", "RMS", "median", "mean (bias)",
                  "max |error|", "threshold", "outliers (frames)")
    else:
        header = ("axis", "unit", "decoded / total", "jitter (1 sigma)", "jump threshold",
                  "jumps (frames)")
    out.append(_html_table(header, rows))
    timing = stats.get("time_ms")
    if timing:
        out.append(_html_table(("mode", "frames", "median (ms)", "95 % (ms)", "max (ms)",
                                "mean (ms)"),
                               [(m, t["n"], f"{t['median']:.2f}", f"{t['p95']:.2f}",
                                 f"{t['max']:.2f}", f"{t['mean']:.2f}")
                                for m, t in timing.items()]))
    return "\n".join(out)


_CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
figure { margin: 1em 0; } img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #555; }
.meta { color: #555; font-size: 0.9em; }
"""


def _html_page(title: str, summary: str, stats: Mapping[str, Any], images: Sequence[tuple],
               extra: Mapping[str, Any] | None, inputs: Sequence[tuple[str, Any]],
               hologram_info: Mapping[str, Any] | None, generated: str) -> str:
    from holopose import __version__
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
             f"<title>{_esc(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{_esc(title)}</h1>",
             f"<p class=\"meta\">generated {_esc(generated)} by holopose "
             f"{_esc(__version__)} (Python {_esc(platform.python_version())})</p>",
             _html_table(("input", "path"), inputs),
             "<h2>Summary</h2>", f"<pre>{_esc(summary)}</pre>",
             "<h2>Statistics</h2>", _stats_tables(stats)]
    if extra:
        rows = [(k, v if isinstance(v, (str, int, float)) else json.dumps(v, default=str))
                for k, v in extra.items()]
        parts += ["<h2>Run</h2>", _html_table(("item", "value"), rows)]
    if hologram_info:
        rows = [(k, round(v, 6) if isinstance(v, float) else v)
                for k, v in hologram_info.items()]
        parts += ["<h2>Hologram decode</h2>", _html_table(("item", "value"), rows)]
    parts.append("<h2>Figures</h2>")
    for path, caption in images:
        parts.append(f"<figure><img src=\"{_data_uri(path)}\" alt=\"{_esc(caption)}\">"
                     f"<figcaption>{_esc(path.name)}: {_esc(caption)}</figcaption></figure>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
