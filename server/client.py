"""`BenchClient`: the bench's REST and WebSocket API for scripts, typed by the service's own models.

    from server.client import BenchClient
    bench = BenchClient("http://127.0.0.1:8000")
    bench.start(profile="cruise_control_gradient", mode="fast")
    bench.wait_until(lambda s: s.status == "idle", timeout=60)
    print(bench.runs(limit=1)[0].summary["passed"])

Every call raises `BenchError` (with the HTTP status and the server's message) when the server refuses.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx

from server.service.models import (
    CampaignRequest,
    CampaignView,
    CanMessageView,
    CommandRecord,
    ControlsUpdate,
    DtcList,
    FaultCatalogue,
    FaultRequest,
    Health,
    ModeRequest,
    ParamsPatch,
    ParamView,
    ProfileView,
    RunPage,
    RunView,
    SignalView,
    SnapshotRequest,
    SnapshotView,
    Stamped,
    StartRequest,
    State,
    StepRequest,
    TruckView,
)

RUNS_PAGE_MAX = 500  # the most runs GET /api/runs gives in one page


class BenchError(RuntimeError):
    """The server refused a request: `status` is the HTTP status, the message its reason."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail


class BenchClient:
    """One client of a bench service (its own client id, so it can hold the control lease)."""

    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None,
                 client_id: str | None = None, timeout_s: float = 600.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.client_id = client_id or f"py-{uuid.uuid4().hex[:8]}"
        headers = {"X-Client-Id": self.client_id}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> BenchClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, method: str, path: str, body=None, **params):
        response = self._http.request(method, f"/api{path}", json=body, params=params or None)
        if response.status_code >= 400:
            try:
                detail = response.json().get("detail", response.text)
            except ValueError:
                detail = response.text
            raise BenchError(response.status_code, str(detail))
        return response.json()

    # --- run control -----------------------------------------------------------------------------------
    def health(self) -> Health:
        """`status` ok, or error with the `reason` (the server answers 503 then)."""
        response = self._http.get("/api/health")
        if response.status_code not in (200, 503):
            raise BenchError(response.status_code, response.text)
        return Health(**response.json())

    def state(self) -> State:
        return State(**self._call("GET", "/state"))

    def start(self, **fields) -> Stamped:
        """`profile=`, or `truck=` with `cycle=`, or neither (by hand); `mode`, `rate`, `step_us`, ..."""
        return Stamped(**self._call("POST", "/sim/start", StartRequest(**fields).model_dump()))

    def pause(self) -> Stamped:
        return Stamped(**self._call("POST", "/sim/pause"))

    def resume(self) -> Stamped:
        return Stamped(**self._call("POST", "/sim/resume"))

    def stop(self) -> Stamped:
        return Stamped(**self._call("POST", "/sim/stop"))

    def reset(self) -> Stamped:
        return Stamped(**self._call("POST", "/sim/reset"))

    def step(self, tasks: int = 1) -> Stamped:
        return Stamped(**self._call("POST", "/sim/step", StepRequest(tasks=tasks).model_dump()))

    def mode(self, mode: str, rate: float | None = None) -> Stamped:
        return Stamped(**self._call("POST", "/sim/mode", ModeRequest(mode=mode, rate=rate).model_dump()))

    def release(self) -> bool:
        return bool(self._call("POST", "/sim/release")["released"])

    def controls(self, **fields) -> Stamped:
        """Some of pedal, brake, gear ("N", "D" or a number), clutch, clutch_pedal, cruise, ..."""
        body = ControlsUpdate(**fields).model_dump(exclude_none=True)
        return Stamped(**self._call("PUT", "/controls", body))

    # --- faults, DTCs, tuning, snapshots ---------------------------------------------------------------
    def faults(self) -> FaultCatalogue:
        return FaultCatalogue(**self._call("GET", "/faults"))

    def add_fault(self, target: str, kind: str, value: float = 0.0) -> Stamped:
        body = FaultRequest(target=target, kind=kind, value=value).model_dump()
        return Stamped(**self._call("POST", "/faults", body))

    def remove_fault(self, fault_id: str) -> Stamped:
        return Stamped(**self._call("DELETE", f"/faults/{fault_id}"))

    def dtcs(self) -> DtcList:
        return DtcList(**self._call("GET", "/dtcs"))

    def clear_dtcs(self) -> Stamped:
        return Stamped(**self._call("POST", "/dtcs/clear"))

    def params(self) -> list[ParamView]:
        return [ParamView(**p) for p in self._call("GET", "/params")]

    def set_params(self, **values: float) -> Stamped:
        return Stamped(**self._call("PATCH", "/params", ParamsPatch(values=values).model_dump()))

    def snapshot(self, label: str = "") -> Stamped:
        return Stamped(**self._call("POST", "/snapshots", SnapshotRequest(label=label).model_dump()))

    def snapshots(self) -> list[SnapshotView]:
        return [SnapshotView(**s) for s in self._call("GET", "/snapshots")]

    def restore(self, snapshot_id: str) -> Stamped:
        return Stamped(**self._call("POST", f"/snapshots/{snapshot_id}/restore"))

    # --- catalogue and runs ----------------------------------------------------------------------------
    def signals(self) -> list[SignalView]:
        return [SignalView(**s) for s in self._call("GET", "/signals")]

    def profiles(self) -> list[ProfileView]:
        return [ProfileView(**p) for p in self._call("GET", "/profiles")]

    def trucks(self) -> list[TruckView]:
        return [TruckView(**t) for t in self._call("GET", "/trucks")]

    def cycles(self) -> list[str]:
        return self._call("GET", "/cycles")

    def can(self) -> list[CanMessageView]:
        return [CanMessageView(**m) for m in self._call("GET", "/can")]

    def runs_page(self, limit: int = 50, offset: int = 0) -> RunPage:
        """`limit` runs (at most 500), newest first, after the first `offset`, with the registry's total."""
        return RunPage(**self._call("GET", "/runs", limit=limit, offset=offset))

    def runs(self, limit: int | None = None) -> list[RunView]:
        """The newest `limit` runs (every run when None), newest first, page by page."""
        runs: list[RunView] = []
        while limit is None or len(runs) < limit:
            size = RUNS_PAGE_MAX if limit is None else min(RUNS_PAGE_MAX, limit - len(runs))
            page = self.runs_page(size, len(runs))
            runs.extend(page.runs)
            if not page.runs or len(runs) >= page.total:
                break
        return runs

    def run(self, run_id: str) -> RunView:
        return RunView(**self._call("GET", f"/runs/{run_id}"))

    def commands(self, run_id: str) -> list[CommandRecord]:
        return [CommandRecord(**c) for c in self._call("GET", f"/runs/{run_id}/commands")]

    def delete_run(self, run_id: str) -> None:
        self._call("DELETE", f"/runs/{run_id}")

    def download(self, run_id: str, path: str | Path, format: str = "mf4") -> Path:  # noqa: A002
        """The run's recording (mf4 or csv) saved to `path`."""
        response = self._http.get(f"/api/runs/{run_id}/recording", params={"format": format})
        if response.status_code >= 400:
            raise BenchError(response.status_code, response.json().get("detail", response.text))
        target = Path(path)
        target.write_bytes(response.content)
        return target

    # --- campaigns -------------------------------------------------------------------------------------
    def start_campaign(self, name: str | None = None, yaml: str | None = None, workers: int = 1,
                       record: bool = False) -> CampaignView:
        """A campaign of campaigns/ by `name`, or a `yaml` document, on `workers` Dask processes."""
        body = CampaignRequest(name=name, yaml=yaml, workers=workers, record=record).model_dump()
        return CampaignView(**self._call("POST", "/campaigns", body))

    def campaigns(self) -> list[CampaignView]:
        return [CampaignView(**c) for c in self._call("GET", "/campaigns")]

    def campaign(self, campaign_id: str) -> CampaignView:
        return CampaignView(**self._call("GET", f"/campaigns/{campaign_id}"))

    def stop_campaign(self, campaign_id: str) -> CampaignView:
        return CampaignView(**self._call("POST", f"/campaigns/{campaign_id}/stop"))

    def campaign_report(self, campaign_id: str) -> str:
        """The campaign's report.html as text."""
        response = self._http.get(f"/api/campaigns/{campaign_id}/report")
        if response.status_code >= 400:
            raise BenchError(response.status_code, response.json().get("detail", response.text))
        return response.text

    def wait_for_campaign(self, campaign_id: str, timeout: float = 600.0,
                          poll_s: float = 0.5) -> CampaignView:
        """Poll the campaign until it has ended (finished, failed or stopped); TimeoutError otherwise."""
        deadline = time.monotonic() + timeout
        while True:
            job = self.campaign(campaign_id)
            if job.status not in ("starting", "running"):
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(f"campaign {campaign_id} still {job.status} after {timeout:g} s")
            time.sleep(poll_s)

    # --- waiting and streaming -------------------------------------------------------------------------
    def wait_until(self, condition: Callable[[State], bool], timeout: float = 60.0,
                   poll_s: float = 0.05) -> State:
        """Poll /api/state until `condition(state)` holds; TimeoutError (with the last state) otherwise."""
        deadline = time.monotonic() + timeout
        while True:
            state = self.state()
            if condition(state):
                return state
            if time.monotonic() > deadline:
                raise TimeoutError(f"condition not met within {timeout:g} s; last state: {state.status} at "
                                   f"{state.time_s:g} s")
            time.sleep(poll_s)

    def stream(self, signals: list[str] | None = None, rate_hz: float = 50.0) -> Iterator[dict]:
        """Frames from the WebSocket, `{"t", "values", "events", ...}`, until the caller stops iterating."""
        from websockets.sync.client import connect

        ws_url = self.url.replace("http://", "ws://", 1).replace("https://", "wss://", 1)
        query = f"?client_id={self.client_id}" + (f"&token={self.token}" if self.token else "")
        with connect(f"{ws_url}/ws{query}", open_timeout=30) as socket:
            socket.send(json.dumps({"subscribe": signals or [], "rate_hz": rate_hz}))
            while True:
                message = json.loads(socket.recv())
                if message.get("type") == "error":
                    raise BenchError(int(message.get("status", 422)), message["message"])
                if message.get("type") == "frame":
                    yield message
