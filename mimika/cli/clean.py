"""``mimika clean``: mend label swaps, remove spikes, fill gaps, stabilise the head, low-pass and
resample a take (METHOD.md §10; docs/cleanup.md).

Steps run in this order, each on the previous one's result: label swaps (``--fix-swaps``), spikes
(``--despike``, made gaps), gap filling (always, unless ``--max-gap 0``), head stabilisation
(``--stabilize``, needs ``--layout``), low-pass (``--lowpass HZ``), resampling (``--rate HZ``),
renumbering (``--first-frame N``).
Each prints one or more lines saying what it did.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mimika._atomic import atomic_path, check_not_input
from mimika.cli.common import non_negative_seconds, positive_number
from mimika.engine import fill_gaps_report, fix_swaps_report, remove_spikes_report, lowpass_report, resample_report, stabilize_report
from mimika.engine.filters import DEFAULT_FILTER_ORDER, MAX_FILTER_ORDER, check_lowpass_cutoff, check_resample_rate, resampled_frames
from mimika.engine.gaps import DEFAULT_FILL_METHOD, DEFAULT_MAX_GAP, FILL_METHODS
from mimika.engine.spikes import DEFAULT_SPIKE_FRAMES, DEFAULT_SPIKE_THRESHOLD, MAX_SPIKE_FRAMES
from mimika.engine.swaps import DEFAULT_SWAP_TOLERANCE
from mimika.errors import OutputError
from mimika.io import read_layout, read_take, write_take
from mimika.io.c3d import c3d_frames_problem, check_c3d_frames, read_c3d_extras
from mimika.io.csvtake import check_csv_frames
from mimika.io.takes import check_take_output

__all__ = ["register", "run"]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "clean",
        help="mend label swaps, remove spikes, fill gaps, stabilise the head, low-pass and resample a marker take",
        description="Clean a marker take (C3D, CSV (wide, Vicon or Motive) or TRC): optionally mend label swaps and remove spikes, fill short gaps from the marker's neighbours "
        "or a spline, optionally bring the markers into head space with the layout's rigid "
        "markers, low-pass (zero lag) and resample. Prints what each step did.",
    )
    p.add_argument("take", help="input take (.c3d, .csv or .trc)")
    p.add_argument("-o", "--output", required=True, help="output take (.c3d or .csv); never the input")
    p.add_argument("--units", choices=("mm", "cm", "m"), default=None,
                   help="the input take's length unit, overriding what the file says (a C3D's POINT:UNITS, a units "
                        "row; a wide CSV is taken as mm): for an export in metres labelled mm, or a unit name "
                        "mimika does not know; OUT is in mm")
    p.add_argument("--layout", help="marker layout (.toml): rigid markers for --stabilize, triangles rank gap neighbours")
    p.add_argument("--fix-swaps", action="store_true",
                   help="find markers whose labels were exchanged and put them back (first, before the gaps)")
    p.add_argument("--swap-tolerance", type=positive_number, default=None, metavar="MM",
                   help=f"with --fix-swaps: a swap must gain more than two markers this far off their "
                   f"predicted paths (default {DEFAULT_SWAP_TOLERANCE:g} mm)")
    p.add_argument("--despike", action="store_true",
                   help="remove samples that leave a marker's path for a few frames and come back (they become gaps, "
                        "filled next)")
    p.add_argument("--spike-threshold", type=positive_number, default=None, metavar="MM",
                   help=f"with --despike: how far off the path a spike's samples are (default {DEFAULT_SPIKE_THRESHOLD:g} mm)")
    p.add_argument("--spike-frames", type=int, default=None, metavar="N",
                   help=f"with --despike: longest spike, frames, 1..{MAX_SPIKE_FRAMES} (default {DEFAULT_SPIKE_FRAMES})")
    p.add_argument("--max-gap", type=non_negative_seconds, default=None, metavar="S",
                   help=f"longest gap filled, seconds (default {DEFAULT_MAX_GAP:g}; 0 fills nothing)")
    p.add_argument("--max-gap-frames", type=int, metavar="N", help="longest gap filled, frames (instead of --max-gap)")
    p.add_argument("--fill", choices=FILL_METHODS, default=None,
                   help=f"gap fill method (default {DEFAULT_FILL_METHOD}: neighbours where >= 3 are visible, else spline)")
    p.add_argument("--stabilize", action="store_true", help="bring the markers into head space (needs --layout)")
    p.add_argument("--neutral-frame", type=int, default=None, metavar="FRAME",
                   help="file frame number whose pose is head space (default: the first frame)")
    p.add_argument("--transforms", metavar="NPZ",
                   help="with --stabilize: write the head transforms (F, 4, 4) and residuals (F,) to this .npz")
    p.add_argument("--lowpass", type=positive_number, metavar="HZ", help="zero-lag Butterworth low-pass cutoff, Hz")
    p.add_argument("--order", type=int, default=None,
                   help=f"Butterworth order of --lowpass, 1..{MAX_FILTER_ORDER} (default {DEFAULT_FILTER_ORDER})")
    p.add_argument("--rate", type=positive_number, metavar="HZ", help="resample to this rate, Hz")
    p.add_argument("--first-frame", type=int, metavar="N",
                   help="number the output's frames from N (a Motive CSV numbers from 0, a C3D from 1..65535); "
                        "--neutral-frame keeps the input's numbers")
    p.add_argument("--quiet", action="store_true", help="no report of the steps (errors still go to stderr)")
    p.set_defaults(func=run, _parser=p)


def run(args) -> int:
    say = (lambda *a, **k: None) if args.quiet else print
    parser = args._parser
    if args.stabilize and not args.layout:
        parser.error("--stabilize needs --layout (the layout's group 'rigid' names the head markers)")
    if args.transforms and not args.stabilize:
        parser.error("--transforms is written by --stabilize; add --stabilize")
    if args.neutral_frame is not None and not args.stabilize:
        parser.error("--neutral-frame picks the head-space pose of --stabilize; add --stabilize")
    if args.swap_tolerance is not None and not args.fix_swaps:
        parser.error("--swap-tolerance sets the test of --fix-swaps; add --fix-swaps")
    for opt in ("spike_threshold", "spike_frames"):
        if getattr(args, opt) is not None and not args.despike:
            parser.error(f"--{opt.replace('_', '-')} sets the test of --despike; add --despike")
    if args.spike_frames is not None and not 1 <= args.spike_frames <= MAX_SPIKE_FRAMES:
        parser.error(f"--spike-frames must be 1..{MAX_SPIKE_FRAMES}, got {args.spike_frames}")
    if args.order is not None and args.lowpass is None:
        parser.error("--order is the filter order of --lowpass; add --lowpass HZ")
    if args.order is not None and not 1 <= args.order <= MAX_FILTER_ORDER:
        parser.error(f"--order must be 1..{MAX_FILTER_ORDER}, got {args.order}")
    if args.max_gap_frames is not None and args.max_gap_frames < 0:
        parser.error(f"--max-gap-frames must be >= 0, got {args.max_gap_frames}")
    if args.max_gap_frames is not None and args.max_gap is not None:  # one limit in two units: one of them was ignored
        parser.error("--max-gap and --max-gap-frames are one limit in seconds or frames; give one")
    if args.max_gap is None:
        args.max_gap = DEFAULT_MAX_GAP
    if args.fill is not None and (args.max_gap_frames == 0 or (args.max_gap_frames is None and args.max_gap == 0)):
        parser.error("--fill is how gaps are filled, and --max-gap 0 fills none; drop one")
    args.fill = DEFAULT_FILL_METHOD if args.fill is None else args.fill
    inputs = [args.take, args.layout]
    check_take_output(args.output)  # before the work: a TRC output is refused, not after gap filling
    check_not_input(args.output, inputs)
    if args.transforms:
        check_not_input(args.transforms, inputs)
        if Path(args.transforms).suffix.lower() != ".npz":
            raise OutputError(f"--transforms must end in .npz, got {args.transforms!r}")
    take = read_take(args.take, units=args.units)
    extras = None
    if Path(args.take).suffix.lower() == ".c3d" and Path(args.output).suffix.lower() == ".c3d":
        extras = read_c3d_extras(args.take)  # analog channels and events, carried into the output
    resampling = args.rate is not None and args.rate != take.rate
    if resampling:  # before the work, not after gap filling
        check_resample_rate(take, args.rate)
    if args.lowpass is not None:
        check_lowpass_cutoff(take, args.lowpass)
    first = take.first_frame if args.first_frame is None else args.first_frame
    n = take.n_frames
    if resampling:
        n = resampled_frames(n, take.rate, args.rate)  # resampling keeps the first frame
    if Path(args.output).suffix.lower() != ".c3d":
        check_csv_frames(first, n)  # --first-frame 1e20: not a file that reads back, nor an int64
    else:
        fits_from_1 = args.first_frame is None and first < 1 and c3d_frames_problem(1, n) is None
        check_c3d_frames(first, n, other_way=", or number it from 1 with --first-frame 1" if fits_from_1 else "")
    dropped = first != take.first_frame and extras is not None and bool(extras.n_channels or extras.n_events)
    if dropped:
        extras = None  # event times and analog samples belong to the source's frame numbers
    layout = read_layout(args.layout) if args.layout else None
    if layout is not None:
        layout.check_take(take.labels)
    say(f"read {args.take}: {take.n_markers} markers, {take.n_frames} frames at {take.rate:g} Hz, "
          f"{int(take.missing.sum())} missing samples" + (f" (read as {args.units})" if args.units else ""))
    if args.fix_swaps:
        tol = DEFAULT_SWAP_TOLERANCE if args.swap_tolerance is None else args.swap_tolerance
        take, wrep = fix_swaps_report(take, tolerance=tol)
        say(*wrep.lines(), sep="\n")
    if args.despike:
        take, prep = remove_spikes_report(
            take, threshold=DEFAULT_SPIKE_THRESHOLD if args.spike_threshold is None else args.spike_threshold,
            max_frames=DEFAULT_SPIKE_FRAMES if args.spike_frames is None else args.spike_frames)
        say(*prep.lines(), sep="\n")
    take, rep = fill_gaps_report(take, layout, max_gap=args.max_gap, max_gap_frames=args.max_gap_frames, method=args.fill)
    for line in rep.lines():
        say(line)
    if args.stabilize:
        row = 0
        if args.neutral_frame is not None:
            row = args.neutral_frame - take.first_frame
            if not 0 <= row < take.n_frames:
                parser.error(f"--neutral-frame must be one of the take's frames {take.first_frame}:"
                             f"{take.first_frame + take.n_frames - 1}, got {args.neutral_frame}")
        take, T, srep = stabilize_report(take, layout, neutral_frame=row)
        for line in srep.lines():
            say(line)
        head = {"transforms": T, "residual": srep.residual, "frames": take.frames}  # written after the take
    if args.lowpass is not None:
        take, frep = lowpass_report(take, args.lowpass, order=DEFAULT_FILTER_ORDER if args.order is None else args.order)
        say(*frep.lines(), sep="\n")
    if args.rate is not None:
        take, rrep = resample_report(take, args.rate, lowpassed_hz=args.lowpass)
        say(*rrep.lines(), sep="\n")
    if first != take.first_frame:
        say(f"renumbered the frames: {take.first_frame}..{take.first_frame + take.n_frames - 1} -> "
            f"{first}..{first + take.n_frames - 1}")
        if args.stabilize:  # the head transforms name OUT's frames
            head["frames"] = head["frames"] + (first - take.first_frame)
        take = take.replace(first_frame=first)
    write_take(take, args.output, extras=extras)  # first: the writer's own checks refuse before anything is written
    say(f"wrote {args.output}: {take.n_markers} markers, {take.n_frames} frames at {take.rate:g} Hz, "
          f"{int(take.missing.sum())} missing samples")
    if args.transforms:
        with atomic_path(args.transforms) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **head)
        say(f"wrote {args.transforms}: head transforms (head space -> capture space) and residuals")
    if extras is not None:
        say(*extras.lines(take), sep="\n")
    if dropped:
        say(f"left out: the source C3D's analog channels and events (--first-frame {first} renumbers the frames)")
    return 0
