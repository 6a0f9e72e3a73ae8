"""`hilbench identify turbo`: identify the LOLIMOT charge-air pressure model and report its quality."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from server.commands.args import float_in, int_in
from server.commands.kernels import compile_kernels
from server.errors import UserInputError


def register(verbs: argparse._SubParsersAction) -> None:
    parser = verbs.add_parser(
        "identify",
        help="identify a LOLIMOT model (the turbocharger's charge-air pressure) from data",
        description="Without --data: train on an APRBS run of the physical turbocharger and validate in "
        "parallel mode on an urban-traffic-like run. With --data: a CSV or MDF4 recording with "
        "pulse_width_ms or injection_quantity_mg, engine_speed_rpm and charge_air_pressure_bar (optional "
        "time_s in CSV); the first 70 % trains, the rest validates.",
    )
    parser.add_argument("target", choices=("turbo",), help="what to identify")
    parser.add_argument("--data", metavar="RECORDING", type=Path, help="CSV or MDF4 (.mf4) recording")
    parser.add_argument("--sample", metavar="S", type=float_in(0.02, 0.5), default=0.2,
                        help="sample time in seconds (default 0.2, as the source)")
    parser.add_argument("--max-models", metavar="N", type=int_in(1, 50), default=40,
                        help="most local models (default 40; validation picks the best tree)")
    parser.add_argument("--out", metavar="MODEL", type=Path, help="save the model here (.npz)")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.sim.identify.turbo import (
        TRAIN_FRACTION,
        identify_turbo,
        load_recording,
        physical_training_data,
        physical_validation_data,
    )
    from server.sim.plant.turbo import TurboParams

    if args.out is not None and not args.out.parent.is_dir():
        raise UserInputError(f"--out {args.out}: folder {args.out.parent} does not exist")
    compile_kernels(["turbo identification"])
    if args.data is None:
        params = TurboParams()
        train = physical_training_data(params, args.sample)
        validation = physical_validation_data(params, args.sample)
        source = "physical model: APRBS training, urban-traffic validation"
    else:
        train, validation = load_recording(args.data, args.sample).split(TRAIN_FRACTION)
        source = f"{args.data}: first {TRAIN_FRACTION:.0%} training, rest validation"
    result = identify_turbo(train, validation, max_models=args.max_models)
    summary = result.summary()
    if args.out is not None:
        result.model.save(args.out)
        summary["model_path"] = str(args.out)
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"turbo identification ({source})")
    print(f"  samples: {train.input_values.size} training, {validation.input_values.size} validation "
          f"at {args.sample:g} s; input {train.input_name}")
    print(f"  local models: {summary['local_models']}, the best on validation of {summary['grown_models']} "
          f"grown ({summary['stop_reason']}); "
          f"training took {summary['train_time_s']:.2f} s")
    print(f"  validation (parallel mode): max |error| {summary['validation_max_abs_error_bar']:.4f} bar, "
          f"RMSE {summary['validation_rmse_bar']:.4f} bar")
    slow = [pole[0] for pole in summary["poles"]]
    fast = [pole[1] for pole in summary["poles"]]
    gains = summary["gains"]
    print(f"  poles: slow {min(slow):.3f}..{max(slow):.3f}, fast {min(fast):.3f}..{max(fast):.3f}"
          f" (largest imaginary part {summary['poles_max_abs_imag']:.3g})")
    ratio = f"{max(gains) / min(gains):.1f}" if min(gains) > 0.0 else "n/a (a gain is not positive)"
    print(f"  static gains (bar per unit of {train.input_name}): {min(gains):.4g}..{max(gains):.4g}, "
          f"highest/lowest {ratio}")
    if args.out is not None:
        print(f"  model saved to {args.out}")
    return 0
