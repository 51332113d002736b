"""The self-contained HTML report: one file, figures embedded as base64 PNG, no scripts.

Opens offline in any browser: a summary table (one row per case, linked to its section),
then per case its status, failure reason, key numbers, warnings and the QC pictures.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import math
from pathlib import Path

FIGURES = (("model.png", "model by face"), ("volume_curve.png", "LV volume curve"),
           ("overlay.png", "segmentation and cleaned mask on the image"),
           ("tet_quality.png", "tet quality"))
TABLE = (("case", "case"), ("status", "status"), ("failed_stage", "stage"), ("reason", "reason"),
         ("n_frames", "frames"), ("edv_ml", "EDV mL"), ("esv_ml", "ESV mL"), ("ef", "EF"),
         ("n_tets", "tets"), ("min_dihedral_deg", "min dihedral°"), ("min_tet_volume_mm3", "min tet mm³"),
         ("wall_time_s", "time s"), ("lv_dice", "LV Dice"), ("flags", "look at"))

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em;color:#222}
h1{margin-bottom:.2em} .muted{color:#666}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#f2f2f2;position:sticky;top:0}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.badge{display:inline-block;padding:1px 8px;border-radius:9px;font-weight:600;color:#fff}
.ok{background:#2e7d32}.failed{background:#c62828}.incomplete{background:#ef6c00}.flagged{background:#f9a825;color:#222}
section.case{border-top:2px solid #ddd;margin-top:1.6em;padding-top:.4em}
.figs{display:flex;flex-wrap:wrap;gap:12px}
figure{margin:0;max-width:100%} figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}
.reason{background:#fdecea;border-left:4px solid #c62828;padding:.4em .8em;white-space:pre-wrap}
ul.warnings{font-size:.85em;max-height:14em;overflow:auto}
"""


def data_uri(png: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(png).read_bytes()).decode("ascii")


def fmt(value, key: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if key == "ef" and isinstance(value, (int, float)):
        return f"{value:.1%}"
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1e4 else f"{value:.0f}"
    return str(value)


def esc(value) -> str:
    return html.escape(fmt(value), quote=True)


def anchor(case: str) -> str:
    return "case-" + "".join(c if c.isalnum() or c in "-_." else "_" for c in str(case))


def badge(row: dict) -> str:
    status = row.get("status") or "?"
    cls = "flagged" if status == "ok" and row.get("flags") else status
    label = "ok, look at flags" if cls == "flagged" else status
    return f'<span class="badge {html.escape(cls)}">{html.escape(label)}</span>'


def summary_table(entries: list[dict]) -> str:
    head = "".join(f"<th>{html.escape(title)}</th>" for _, title in TABLE)
    body = []
    for entry in entries:
        row = entry["row"]
        cells = []
        for key, _ in TABLE:
            value = row.get(key)
            if key == "case":
                cells.append(f'<td><a href="#{anchor(value)}">{esc(value)}</a></td>')
            elif key == "status":
                cells.append(f"<td>{badge(row)}</td>")
            elif key == "failed_stage" and row.get("failed_frame"):
                cells.append(f"<td>{esc(value)} (frame {esc(row['failed_frame'])})</td>")
            else:
                numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
                text = html.escape(fmt(value, key))
                cells.append(f'<td class="num">{text}</td>' if numeric else f"<td>{text}</td>")
        body.append(f'<tr class="case-row" data-case="{esc(row["case"])}" data-status="{esc(row["status"])}">'
                    + "".join(cells) + "</tr>")
    return (f'<table id="summary"><thead><tr>{head}</tr></thead><tbody>' + "\n".join(body)
            + "</tbody></table>")


def key_values(metrics: dict, row: dict) -> str:
    mesh, caps = metrics.get("mesh") or {}, metrics.get("caps") or {}
    items = [("frames", row.get("n_frames")), ("reference frame", row.get("reference_frame")),
             ("LV volume source", metrics.get("lv_volume_source")), ("EDV (mL)", row.get("edv_ml")),
             ("ESV (mL)", row.get("esv_ml")), ("stroke volume (mL)", row.get("stroke_volume_ml")),
             ("EF", fmt(row.get("ef"), "ef")),
             ("nodes / tets", f"{fmt(mesh.get('n_points'))} / {fmt(mesh.get('n_tets'))}" if mesh else None),
             ("dihedral angles (deg)", f"{fmt(mesh.get('min_dihedral_deg'))} - {fmt(mesh.get('max_dihedral_deg'))}"
              if mesh else None),
             ("radius ratio mean / max", f"{fmt(mesh.get('mean_radius_ratio'))} / {fmt(mesh.get('max_radius_ratio'))}"
              if mesh else None),
             ("min tet volume, all frames (mm³)", row.get("min_tet_volume_mm3"))]
    for name, cap in caps.items():
        items.append((f"{name} cap: planarity (mm) / area (mm²)",
                      f"{fmt(cap.get('planarity_mm'))} / {fmt(cap.get('area_mm2'))}"))
    if metrics.get("trimming"):
        items.append(("trimming", _compact(metrics["trimming"])))
    sim = metrics.get("simulation") or {}
    if sim.get("n_time_steps"):
        items.append(("solver run", f"{sim['n_time_steps']} steps of {fmt(sim.get('time_step_s'))} s in "
                                    f"{sim.get('n_segments')} segments, {fmt(sim.get('n_nodes'))} nodes"))
        items.append(("estimated solver time per cycle (h)",
                      f"{fmt(sim.get('estimated_hours_per_cycle'))} ({sim.get('estimated_cost_basis')})"))
    items += [("wall time total (s)", row.get("wall_time_s")), ("peak memory (MB)", row.get("peak_rss_mb"))]
    per_rule = metrics.get("wall_time_s_per_rule") or {}
    if per_rule:
        items.append(("wall time per rule (s)", ", ".join(f"{k} {v:.1f}" for k, v in per_rule.items())))
    lines = "".join(f"<tr><th>{html.escape(k)}</th><td>{esc(v)}</td></tr>" for k, v in items
                    if v not in (None, "", " / "))
    return f'<table class="metrics">{lines}</table>'


def _compact(value, depth: int = 0) -> str:
    if isinstance(value, dict):
        return "; ".join(f"{k}: {_compact(v, depth + 1)}" for k, v in value.items())
    if isinstance(value, list):
        return "[" + ", ".join(_compact(v, depth + 1) for v in value[:8]) + (", …" if len(value) > 8 else "") + "]"
    return fmt(value)


def evaluation_block(evaluation: dict | None) -> str:
    if not evaluation:
        return ""
    parts = ["<h3>against truth</h3>"]
    dice, assd = evaluation.get("mean_dice") or {}, evaluation.get("mean_assd_mm") or {}
    if dice:
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td class='num'>{esc(v)}</td>"
                       f"<td class='num'>{esc(assd.get(k))}</td></tr>" for k, v in dice.items())
        parts.append(f"<table><tr><th>structure</th><th>mean Dice</th><th>mean ASSD mm</th></tr>{rows}</table>")
    ef = [(k, evaluation.get(k)) for k in ("truth_ef", "pipeline_ef", "pipeline_ef_error_points", "seg_ef")]
    parts.append("<p>" + ", ".join(f"{k.replace('_', ' ')} {esc(v)}" for k, v in ef if v is not None) + "</p>")
    return "".join(parts)


def case_section(entry: dict) -> str:
    row, metrics = entry["row"], entry.get("metrics") or {}
    case = row["case"]
    parts = [f'<section class="case" id="{anchor(case)}"><h2>{esc(case)} {badge(row)}</h2>',
             f'<p class="muted">{esc(entry.get("path"))}</p>']
    if row.get("status") != "ok" and row.get("reason"):
        stage = row.get("failed_stage") or ""
        where = f"stage {stage}" + (f", frame {row['failed_frame']}" if row.get("failed_frame") else "")
        parts.append(f'<div class="reason"><b>{html.escape(where if stage else row["status"])}</b>: '
                     f'{esc(row["reason"])}</div>')
    for failure in entry.get("failures", [])[1:]:
        parts.append(f'<div class="reason">also: {esc(failure.get("stage"))}: {esc(failure.get("reason"))}</div>')
    if row.get("flags"):
        parts.append(f"<p><b>look at:</b> {esc(row['flags'])}</p>")
    if metrics:
        parts.append(key_values(metrics, row))
    warnings = metrics.get("warnings") or []
    if warnings:
        items = "".join(f"<li>{esc(w)}</li>" for w in warnings)
        parts.append(f"<details><summary>{len(warnings)} warning(s)</summary>"
                     f'<ul class="warnings">{items}</ul></details>')
    qc_dir = entry.get("qc_dir")
    figures = [(qc_dir / name, caption) for name, caption in FIGURES if qc_dir and (qc_dir / name).is_file()
               and (qc_dir / name).stat().st_size > 0]
    if figures:
        parts.append('<div class="figs">' + "".join(
            f'<figure><img class="qc-figure" alt="{esc(case)}: {html.escape(caption)}" src="{data_uri(path)}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>" for path, caption in figures) + "</div>")
    elif row.get("status") == "ok":
        parts.append('<p class="muted">no QC figures yet</p>')
    parts.append(evaluation_block(entry.get("evaluation")))
    parts.append("</section>")
    return "\n".join(parts)


def render_report(entries: list[dict], title: str = "heartmodel cohort report", evaluation_csv=None) -> str:
    rows = [e["row"] for e in entries]
    counts = {s: sum(r.get("status") == s for r in rows) for s in ("ok", "failed", "incomplete")}
    flagged = sum(r.get("status") == "ok" and bool(r.get("flags")) for r in rows)
    stamp = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    header = (f"<h1>{html.escape(title)}</h1><p class='muted'>{len(rows)} case(s), written {stamp}: "
              f"<span class='badge ok'>{counts['ok']} ok</span> "
              f"<span class='badge flagged'>{flagged} ok with flags</span> "
              f"<span class='badge failed'>{counts['failed']} failed</span> "
              f"<span class='badge incomplete'>{counts['incomplete']} incomplete</span></p>"
              "<p class='muted'>Failed: a stage raised an error (its reason is shown). Incomplete: nothing "
              "failed but the final model is missing (not run yet or interrupted). Flags: thresholds in "
              "config <code>qc.flags</code>.</p>")
    note = (f"<p class='muted'>Evaluation against truth: {html.escape(str(evaluation_csv))}</p>"
            if evaluation_csv and Path(evaluation_csv).exists() else "")
    body = header + summary_table(entries) + note + "\n".join(case_section(e) for e in entries)
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{CSS}</style></head><body>{body}</body></html>\n")
