"""The identified turbocharger as the closed loop's sampled-data model (seeds/001, 3.3).

The LOLIMOT surrogate (`LolimotTurbo`, `turbo_lolimot_step`) replaces the physical mean-value turbocharger
by the identified p2(k) = f(u(k), u(k-1), n(k), n(k-1), p2(k-1), p2(k-2)), evaluated once per sample
period; the setting `turbo: physical | lolimot:PATH` chooses (`parse_turbo_setting`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from server.errors import UserInputError
from server.sim.identify.lolimot import LolimotModel, narx_state_size, narx_steady_output, narx_step

TURBO_INPUT_NAMES = ("injection_quantity_mg", "pulse_width_ms")


@dataclass(frozen=True)
class LolimotTurbo:
    """An identified charge-air pressure model, compiled for `turbo_lolimot_step`."""

    path: Path
    model_arr: np.ndarray
    sample_s: float
    input_name: str  # what the model's first input is: injection_quantity_mg or pulse_width_ms

    def new_state(self) -> np.ndarray:
        """The model's own small state: inputs now, past inputs and past pressures, scratch."""
        return np.zeros(narx_state_size(self.model_arr), dtype=np.float64)

    def settle(self, state: np.ndarray, first_input: float, engine_speed_rpm: float, guess_bar: float
               ) -> float:
        """Prime `state` as after a long time at constant inputs; returns that steady pressure [bar]."""
        inputs = np.array([first_input, engine_speed_rpm], dtype=np.float64)
        return narx_steady_output(self.model_arr, state, inputs, float(guess_bar), 200)


def load_lolimot_turbo(path: str | Path) -> LolimotTurbo:
    """Load a model saved by `hilbench identify turbo --out PATH` and check it is a turbo NARX model."""
    model = LolimotModel.load(path)
    if model.narx is None or model.narx.input_count != 2 or model.sample_s is None:
        raise UserInputError(
            f"LOLIMOT model file {path} is not a turbo model (2-input NARX with a sample time)"
        )
    input_name = model.names[0] if model.names else ""
    if input_name not in TURBO_INPUT_NAMES:
        raise UserInputError(f"LOLIMOT model file {path}: first input must be one of {TURBO_INPUT_NAMES}, "
                             f"got {input_name!r}")
    return LolimotTurbo(Path(path), model.compile(), float(model.sample_s), input_name)


def parse_turbo_setting(value: str, base_dir: Path | None = None) -> LolimotTurbo | None:
    """`physical` gives None (the mean-value model); `lolimot:PATH` loads that model, PATH relative to
    `base_dir` (the truck or profile file's folder) unless absolute."""
    text = str(value).strip()
    if text == "physical":
        return None
    if text.startswith("lolimot:") and len(text) > len("lolimot:"):
        path = Path(text[len("lolimot:"):])
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        return load_lolimot_turbo(path)
    raise UserInputError(f"`turbo` must be `physical` or `lolimot:PATH`, got {text!r}")


@njit(cache=True, nogil=True)
def turbo_lolimot_step(
    model_arr: np.ndarray, narx_state: np.ndarray, first_input: float, engine_speed_rpm: float
) -> float:
    """Charge-air pressure [bar] at the end of a sample period from the mean injection quantity (or pulse
    width) over that period and the engine speed at its end; shifts the model's history."""
    narx_state[0] = first_input
    narx_state[1] = engine_speed_rpm
    return narx_step(model_arr, narx_state)
