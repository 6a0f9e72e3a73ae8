"""What there is: signals, driver profiles, trucks, VECTO cycles, and the CAN bus's messages."""

from __future__ import annotations

from functools import lru_cache

from fastapi import APIRouter

from server.api.deps import SessionDep, query
from server.service.models import CanMessageView, ProfileView, SignalView, TruckView
from server.service.specs import profile_names, profile_summary, truck_argument, vecto_cycles, vecto_jobs
from server.sim.ecu.fmr import fmr_params_for_engine
from server.sim.scenarios.recording import unit_for_signal
from server.sim.scenarios.signals import signal_description
from server.sim.trucks.presets import PRESETS, load_truck

router = APIRouter(tags=["catalogue"])


@router.get("/signals", response_model=list[SignalView], summary="Every signal with its unit and meaning")
async def signals(session: SessionDep):
    names = session.run.names if session.run is not None else session.signal_names
    return [SignalView(name=n, unit=unit_for_signal(n), description=signal_description(n)) for n in names]


@router.get("/profiles", response_model=list[ProfileView], summary="The closed-loop driver profiles")
def profiles():
    return [ProfileView(**profile_summary(name)) for name in profile_names()]


@router.get("/trucks", response_model=list[TruckView], summary="Presets and the VECTO jobs found")
def trucks():
    return truck_views()


@lru_cache(maxsize=1)
def truck_views() -> list[TruckView]:
    """Each truck loaded once per process (a VECTO job reads several files)."""
    views = []
    for name in [*sorted(PRESETS), *vecto_jobs()]:
        truck = load_truck(truck_argument(name))
        views.append(TruckView(name=name, source=truck.source, gears=len(truck.gearbox.gears),
                               engine_brake_stages=fmr_params_for_engine(truck.engine).engine_brake_stages,
                               mass_kg=truck.vehicle.total_mass_kg))
    return views


@router.get("/cycles", response_model=list[str], summary="VECTO cycles (with a truck, a run follows one)")
def cycles():
    return vecto_cycles()


@router.get("/can", response_model=list[CanMessageView], summary="The CAN bus's messages, decoded")
async def can(session: SessionDep):
    """Each DBC message with its latest signals as the receiving unit decoded them, and its rate."""
    return await query(session, "can")
