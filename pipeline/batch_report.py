"""A batch's summary files: batch.json (every scene's record), batch.csv (one row per scene) and
index.html (one self-contained page, no scripts or external files: a table with each scene's
status, held-out PSNR, time and links to its report, mesh and videos, relative to the batch folder)."""

from __future__ import annotations

import csv
import html
import io
import json
from pathlib import Path

from .safe_write import write_text_atomic

CSV_COLUMNS = ["name", "status", "heldout_psnr", "seconds", "stages_ran", "stages_reused", "input", "error"]


def _row(rec: dict) -> dict:
    actions = list(rec["stages"].values())
    return {
        "name": rec["name"],
        "status": rec["status"],
        "heldout_psnr": "" if rec["heldout_psnr"] is None else f"{rec['heldout_psnr']:.3f}",
        "seconds": f"{rec['seconds']:.1f}",
        "stages_ran": actions.count("ran"),
        "stages_reused": actions.count("reused"),
        "input": rec["input"],
        "error": (rec["error"] or "").splitlines()[0] if rec["error"] else "",
    }


def _html(records: list[dict], title: str) -> str:
    esc = html.escape
    rows = []
    for rec in records:
        r = _row(rec)
        links = " ".join(
            f'<a href="{esc(f)}">{esc(Path(f).name)}</a>'
            for stage in ("report", "mesh", "video")
            for f in rec["files"].get(stage, [])
        )
        status = (
            esc(rec["status"]) if rec["status"] == "ok" else f"{esc(rec['status'])}<pre>{esc(rec['error'] or '')}</pre>"
        )
        rows.append(
            f'<tr class="{esc(rec["status"])}"><td>{esc(rec["name"])}</td><td>{status}</td>'
            f"<td>{esc(r['heldout_psnr'] or '-')}</td><td>{esc(r['seconds'])}</td>"
            f"<td>{r['stages_ran']} ran, {r['stages_reused']} reused</td><td>{links}</td></tr>"
        )
    ok = sum(rec["status"] == "ok" for rec in records)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:left;vertical-align:top}}
tr.failed{{background:#fee}}pre{{white-space:pre-wrap;margin:0;font-size:85%}}</style></head>
<body><h1>{esc(title)}</h1><p>{ok} of {len(records)} scenes finished.</p>
<table><thead><tr><th>scene</th><th>status</th><th>held-out PSNR (dB)</th><th>time (s)</th><th>stages</th>
<th>outputs</th></tr></thead>
<tbody>
{chr(10).join(rows)}
</tbody></table></body></html>
"""


def write_batch_report(out: Path, records: list[dict]) -> list[Path]:
    """batch.json, batch.csv and index.html into `out`; returns their paths."""
    out = Path(out)
    paths = [out / "batch.json", out / "batch.csv", out / "index.html"]
    write_text_atomic(paths[0], json.dumps({"scenes": records}, indent=1))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, CSV_COLUMNS)
    writer.writeheader()
    writer.writerows(_row(rec) for rec in records)
    write_text_atomic(paths[1], buf.getvalue())
    write_text_atomic(paths[2], _html(records, f"rtrf-pipeline batch: {out.name}"))
    return paths
