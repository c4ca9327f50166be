"""The job report: ``report.md`` and ``report.html`` at the top of the output folder.

Built from the units' manifests (their ``summary`` and ``outputs``), so a rerun that redid
nothing writes the same report.  Per unit: the clean-up (gaps filled and left, stabilisation
residual), the retargeting numbers, the fiducials found on the target, the plots and images
of :mod:`mimika.job.plots`, a contact sheet of the rendered frames and every output file as a
relative link with its size.  Images are linked relatively (the HTML is viewable in place).
No dates or timings: the same inputs give the same report.
"""

from __future__ import annotations

import html
from pathlib import Path

from mimika._atomic import atomic_open
from mimika.engine.solve import calibration_text, settings_text
from mimika.job.manifest import MANIFEST_NAME, read_manifest
from mimika.job.spec import CleanupSpec, JobSpec, job_units
from mimika.job.unit import PLOTS, REPORT_DIR, UnitResult

__all__ = ["write_report", "REPORT_MD", "REPORT_HTML"]

REPORT_MD = "report.md"
REPORT_HTML = "report.html"

_CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 8px;font-size:90%;text-align:left}
img{max-width:100%;border:1px solid #ddd;margin:.3em 0}.fail{color:#b00}code{background:#f4f4f4}"""


def _g(x) -> str:
    """A number for the report: 4 significant digits (integers as they are), '?' when absent."""
    if x is None:
        return "?"
    return str(x) if isinstance(x, int) else f"{float(x):.4g}"


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def _solve_line(sv: dict) -> str:
    """The unit's solve onto its target's shapes (docs/solve.md), in one line."""
    if "skipped" in sv:
        return f"not solved: {sv['skipped']} (the curves and the blend-shape USD are made for targets with shapes)"
    settings = settings_text(sv["ridge"], sv["smooth"], sv["sparsity"], sv["bounds"], excluded=sv.get("excluded", 0),
                             reweighted=sv.get("reweighted", 0), own_bounds=sv.get("own_bounds", 0),
                             exclusive=sv.get("exclusive", 0), held=sv.get("exclusive_held"), own_ridge=sv.get("own_ridge", 0))
    line = (f"solved {sv['solved_frames']} of {sv['frames']} frames onto {sv['shapes']} shapes of `{sv['shapes_file']}` "
            f"({settings})")
    if sv["residual_rms_mm"] is not None:
        line += (f": marker residual RMS {sv['residual_rms_mm']:.3f} mm, worst {sv['worst_mm']:.3f} mm at frame "
                 f"{sv['worst_frame']}; {sv['active_per_frame']:.1f} shapes active per frame (|w| > 0.001)")
    if sv.get("calibration"):
        line += f"; {calibration_text(sv['calibration'])}"
    return line


def _cleanup_line(c: CleanupSpec) -> str:
    """The job's ``[cleanup]`` settings, in the order its steps run."""
    steps = ([f"label swaps mended (tolerance {c.swap_tolerance:g} mm)"] if c.swaps else []) + (
        [f"spikes removed (over {c.spike_threshold:g} mm off the path, up to {c.spike_frames} frames)"] if c.despike else [])
    limit = f"{c.max_gap:g} s" if c.max_gap_frames is None else f"{c.max_gap_frames} frames"
    how = {"neighbours": " from neighbours only", "spline": " by spline only"}.get(c.fill, "")
    steps += [f"gaps up to {limit} filled{how}",
              f"low-pass {'off' if c.lowpass is None else f'{c.lowpass:g} Hz (Butterworth order {c.order})'}",
              f"rate {'as captured' if c.rate is None else f'{c.rate:g} Hz'}",
              f"outputs in {'head space (head motion removed)' if c.stabilize else 'capture space (head motion kept)'}"]
    return f"Clean-up: {'; '.join(steps)}."


def _blocks(job: JobSpec, results: dict[str, UnitResult]) -> list[tuple]:
    """The report as a list of blocks: ("h", level, text), ("p", text), ("list", items),
    ("table", header, rows), ("img", rel, caption), ("files", rows)."""
    units = job_units(job)
    out: list[tuple] = [("h", 1, f"mimika job {job.name}")]
    n_fail = sum(1 for u in units if u.name in results and not results[u.name].ok)
    out.append(("p", f"Job file `{job.source.name}`: {len(job.takes)} take(s) x {len(job.targets)} target(s) = "
                     f"{len(units)} unit(s); {len(units) - n_fail} done, {n_fail} failed."))
    rows = []
    for u in units:
        r = results.get(u.name)
        man = read_manifest(job.output / u.name / MANIFEST_NAME)
        state = "failed: " + r.error if r is not None and not r.ok else ("done" if man and man.get("complete") else "not done")
        rows.append((u.name, u.take.name, u.target.name, state))
    out.append(("table", ("unit", "take", "target", "state"), rows))
    out.append(("p", _cleanup_line(job.cleanup)))
    for u in units:
        out.append(("h", 2, u.name))
        r = results.get(u.name)
        if r is not None and not r.ok:
            out.append(("fail", f"This unit failed: {r.error}"))
        man = read_manifest(job.output / u.name / MANIFEST_NAME)
        if not man or not man.get("summary"):
            out.append(("p", "No results recorded for this unit."))
            continue
        s = man["summary"]
        out.append(("p", f"Take `{Path(s['take']).name}` ({s['markers']} markers, {s['frames']} frames at {s['rate']:g} Hz, "
                         f"first frame {s['first_frame']}) retargeted onto `{Path(s['mesh']).name}` (target `{s['target']}`)."))
        out.append(("h", 3, "Clean-up"))
        g = s["gaps"]
        out.append(("list", [f"missing samples: {g['missing_before']} before filling, {g['missing_after']} after",
                             f"gaps filled: {g['filled']} ({g['filled_samples']} samples); left missing: "
                             f"{g['unfilled']} ({g['unfilled_samples']} samples)"] + list(s["cleanup"])))
        st = s["stabilization_mm"]
        if st["median"] is not None:
            out.append(("p", f"Stabilisation residual (mm RMS over the rigid markers): median {st['median']}, "
                             f"95th percentile {st['p95']}, max {st['max']}."))
        rt = s["retarget"]
        out.append(("h", 3, "Retargeting and rig"))
        js, pd = rt.get("jacobian_scale") or {}, rt.get("placement_distance_mm") or {}
        gains = ", ".join(f"{k} {_g(v)}" for k, v in (rt.get("gains") or {}).items()) or "none"
        items = [f"warp scale {_g(rt.get('warp_scale'))}, fiducial fit max {_g(rt.get('warp_fit_max_mm'))} mm, "
                 f"fiducials shared {len(rt.get('fiducials_shared', []))}",
                 f"marker placement distance mean {_g(pd.get('mean'))} mm, max {_g(pd.get('max'))} mm; closest-point "
                 f"fallbacks: {', '.join(rt.get('placement_fallbacks') or []) or 'none'}",
                 f"Jacobian scale {_g(js.get('min'))}..{_g(js.get('max'))}; gains {gains}",
                 f"missing retargeted samples {rt.get('missing_samples')}"]
        counts = (s.get("rig") or {}).get("counts")
        if counts:
            items.append("rig: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
        fo = s.get("folds")
        if fo:
            items.append(f"folds (faces turned over in head space; docs/rig.md, Known limits): worst frame {fo['worst_frame']} "
                         f"({_g(fo['worst_mm2'])} mm² of rest area), {fo['frames_over']} of {fo['frames']} frames over "
                         f"{_g(fo['threshold_mm2'])} mm², median {_g(fo['median_mm2'])} mm²"
                         + (f", {fo['not_judged']} frame{'s' * (fo['not_judged'] != 1)} not judged (missing markers)"
                            if fo.get("not_judged") else ""))
        if s.get("jaw"):
            items.append(f"USD {s['jaw']}")
        if s.get("shapes_jaw"):
            items.append(f"blend-shape USD {s['shapes_jaw']}")
        out.append(("list", items))
        sv = s.get("solve")
        if sv:
            out.append(("h", 3, "Blend-shape solve"))
            out.append(("list", [_solve_line(sv)]))
        out.append(("h", 3, "Fiducials on the target"))
        out.append(("p", f"{len(s['fiducials'])} fiducials, {s['fiducials_source']}."))
        out.append(("table", ("fiducial", "x mm", "y mm", "z mm"), [(n, *p) for n, p in s["fiducials"].items()]))
        if s.get("notes"):
            out.append(("list", [f"note: {n}" for n in s["notes"]]))
        outputs = man["outputs"]
        out.append(("h", 3, "Plots"))
        for name, caption in PLOTS.items():
            rel = f"{u.name}/{REPORT_DIR}/{name}"
            if rel in outputs:
                out.append(("img", rel, caption))
        out.append(("h", 3, "Output files"))
        frames = [k for k, e in outputs.items() if e["kind"] == "frame"]
        rows = []
        if frames:
            total = sum(outputs[k]["size"] for k in frames)
            rows.append((frames[0], f"{len(frames)} frame files, first of them", _size(total)))
        for k, e in outputs.items():
            if e["kind"] not in ("frame", "plot"):
                rows.append((k, e["kind"], _size(e["size"])))
        rows.append((f"{u.name}/{MANIFEST_NAME}", "manifest", ""))
        out.append(("files", rows))
    return out


def _md(blocks) -> str:
    lines: list[str] = []
    for b in blocks:
        kind = b[0]
        if kind == "h":
            lines += [f"{'#' * b[1]} {b[2]}", ""]
        elif kind == "p":
            lines += [b[1], ""]
        elif kind == "fail":
            lines += [f"**{b[1]}**", ""]
        elif kind == "list":
            lines += [f"- {x}" for x in b[1]] + [""]
        elif kind == "table":
            lines.append("| " + " | ".join(b[1]) + " |")
            lines.append("|" + "---|" * len(b[1]))
            lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in b[2]]
            lines.append("")
        elif kind == "img":
            lines += [f"![{b[2]}]({b[1]})", ""]
        elif kind == "files":
            lines += ["| file | what | size |", "|---|---|---|"]
            lines += [f"| [{rel}]({rel}) | {what} | {size} |" for rel, what, size in b[1]] + [""]
    return "\n".join(lines).rstrip() + "\n"


def _inline(text: str) -> str:
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def _html(title: str, blocks) -> str:
    h = [f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>",
         f"<style>{_CSS}</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind == "h":
            h.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
        elif kind == "p":
            h.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "fail":
            h.append(f"<p class=\"fail\"><b>{html.escape(b[1])}</b></p>")
        elif kind == "list":
            h.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in b[1]) + "</ul>")
        elif kind == "table":
            h.append("<table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in b[1]) + "</tr>"
                     + "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in b[2])
                     + "</table>")
        elif kind == "img":
            h.append(f"<figure><img src=\"{html.escape(b[1])}\" alt=\"{html.escape(b[2])}\">"
                     f"<figcaption>{html.escape(b[2])}</figcaption></figure>")
        elif kind == "files":
            h.append("<table><tr><th>file</th><th>what</th><th>size</th></tr>"
                     + "".join(f"<tr><td><a href=\"{html.escape(rel)}\">{html.escape(rel)}</a></td><td>{html.escape(w)}</td>"
                               f"<td>{html.escape(s)}</td></tr>" for rel, w, s in b[1]) + "</table>")
    h.append("</body></html>\n")
    return "\n".join(h)


def write_report(job: JobSpec, results: dict[str, UnitResult] | None = None) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` in ``job.output`` (atomically); returns both paths.

    ``results`` (unit name -> :class:`UnitResult` of this run) adds the failures of this run;
    everything else comes from the manifests.
    """
    blocks = _blocks(job, results or {})
    md, page = job.output / REPORT_MD, job.output / REPORT_HTML
    with atomic_open(md, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(_md(blocks))
    with atomic_open(page, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(_html(f"mimika job {job.name}", blocks))
    return md, page
