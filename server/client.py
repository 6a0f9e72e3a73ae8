"""`BenchClient`: the bench's REST and WebSocket API for scripts, typed by the service's own models.

    from server.client import BenchClient
    bench = BenchClient("http://127.0.0.1:8000")
    bench.start(profile="cruise_control_gradient", mode="fast")
    bench.wait_until(lambda s: s.status == "idle", timeout=60)
    print(bench.runs(limit=1)[0].summary["passed"])

Every call raises `BenchError` (with the HTTP status and the server's message) when the server refuses;
`LeaseLost` when this client held the control lease and it lapsed (the server released the pedal).
The client gets its id from the server on its first request; while it waits (`wait_until`) or streams
(`stream`), it renews the lease it holds, so a script keeps control for as long as it runs.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx

from server.service.models import (
    CampaignRequest,
    CampaignResumeRequest,
    CampaignView,
    CanMessageView,
    ClientView,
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
    TableView,
    TruckView,
)

RENEW_S = 2.0  # how often a waiting or streaming client renews the lease it holds (the lease is 10 s)
CHANGING = ("POST", "PUT", "PATCH", "DELETE")
NOT_CONTROL = ("/api/sim/release", "/api/sim/renew", "/api/clients")
RUNS_PAGE_MAX = 500  # the most runs GET /api/runs gives in one page


class BenchError(RuntimeError):
    """The server refused a request: `status` is the HTTP status, the message its reason."""

    def __init__(self, status: int, detail: str, reason: str | None = None) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail
        self.reason = reason


class LeaseLost(BenchError):
    """This client's control lease lapsed: the server released the pedal and did not do what was asked.
    The next control call takes control again."""


def issued_headers(url: str, label: str = "script") -> dict[str, str]:
    """The X-Client-Id header of a new client of the bench at `url` (issued by POST /api/clients), for a
    plain httpx client; raises BenchError if the server refuses."""
    response = httpx.post(url.rstrip("/") + "/api/clients", json={"label": label})
    if response.status_code >= 400:
        raise BenchClient._refusal(response)
    return {"X-Client-Id": response.json()["client_id"]}


def _error(status: int, detail: str, reason: str | None) -> BenchError:
    return (LeaseLost if reason == "lease_lapsed" else BenchError)(status, detail, reason)


class BenchClient:
    """One client of a bench service: its own id, issued by the server (a secret, sent as X-Client-Id),
    so it can hold the control lease; others see it as `name`."""

    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None, label: str = "script",
                 timeout_s: float = 600.0) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.label = label
        self.client_id: str | None = None
        self.name: str | None = None
        self._in_control = False
        self._last_renew = 0.0
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout_s)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> BenchClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def register(self) -> ClientView:
        """A new id from the server (done by the first request, and again after a server restart)."""
        response = self._http.post("/api/clients", json={"label": self.label})
        if response.status_code >= 400:
            raise self._refusal(response)
        issued = ClientView(**response.json())
        self.client_id, self.name = issued.client_id, issued.name
        self._http.headers["X-Client-Id"] = issued.client_id
        return issued

    @staticmethod
    def _refusal(response: httpx.Response) -> BenchError:
        try:
            data = response.json()
            detail, reason = data.get("detail", response.text), data.get("reason")
        except ValueError:
            detail, reason = response.text, None
        return _error(response.status_code, str(detail), reason)

    def _request(self, method: str, path: str, **kwargs) -> httpx.Response:
        if self.client_id is None:
            self.register()
        response = self._http.request(method, path, **kwargs)
        if response.status_code == 403 and response.json().get("reason") == "unknown_client":
            self.register()  # the server restarted and forgot the id it issued
            response = self._http.request(method, path, **kwargs)
        if response.status_code >= 400:
            refusal = self._refusal(response)
            if isinstance(refusal, LeaseLost):
                self._in_control = False
            raise refusal
        if method in CHANGING and path not in NOT_CONTROL:
            self._in_control, self._last_renew = True, time.monotonic()
        return response

    def _call(self, method: str, path: str, body=None, **params):
        return self._request(method, f"/api{path}", json=body, params=params or None).json()

    def renew(self) -> bool:
        """Keep the control lease this client holds (a sign of life); LeaseLost if it has lapsed."""
        self._last_renew = time.monotonic()
        return bool(self._request("POST", "/api/sim/renew").json()["renewed"])

    def _keep_lease(self) -> None:
        if self._in_control and time.monotonic() - self._last_renew >= RENEW_S:
            self.renew()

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
        self._in_control = False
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

    def tables(self) -> list[TableView]:
        """The ECU's curves and maps with their axes; set one whole by `set_params(name=[...])`."""
        return [TableView(**t) for t in self._call("GET", "/params/tables")]

    def set_params(self, **values: float | list) -> Stamped:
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
        response = self._request("GET", f"/api/runs/{run_id}/recording", params={"format": format})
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

    def resume_campaign(self, campaign_id: str, workers: int | None = None,
                        record: bool | None = None) -> CampaignView:
        """Make the runs an interrupted, stopped or failed campaign lacks (workers, record: its own by
        default)."""
        body = CampaignResumeRequest(workers=workers, record=record).model_dump()
        return CampaignView(**self._call("POST", f"/campaigns/{campaign_id}/resume", body))

    def campaign_report(self, campaign_id: str) -> str:
        """The campaign's report.html as text."""
        return self._request("GET", f"/api/campaigns/{campaign_id}/report").text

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
        """Poll /api/state until `condition(state)` holds, renewing the lease this client holds; TimeoutError
        (with the last state) otherwise, LeaseLost if the lease lapsed all the same."""
        deadline = time.monotonic() + timeout
        while True:
            self._keep_lease()
            state = self.state()
            if condition(state):
                return state
            if time.monotonic() > deadline:
                raise TimeoutError(f"condition not met within {timeout:g} s; last state: {state.status} at "
                                   f"{state.time_s:g} s")
            time.sleep(poll_s)

    def stream(self, signals: list[str] | None = None, rate_hz: float = 50.0) -> Iterator[dict]:
        """Frames from the WebSocket, `{"t", "values", "events", ...}`, until the caller stops iterating. The
        socket is this client's: while the caller reads frames, it renews the lease this client holds, and
        raises LeaseLost as soon as the server says that lease lapsed."""
        from websockets.sync.client import connect

        if self.client_id is None:
            self.register()
        ws_url = self.url.replace("http://", "ws://", 1).replace("https://", "wss://", 1)
        query = f"?client_id={self.client_id}" + (f"&token={self.token}" if self.token else "")
        lapsed = {"kind": "lease", "name": "expired", "detail": f"holder {self.name}"}
        with connect(f"{ws_url}/ws{query}", open_timeout=30) as socket:
            socket.send(json.dumps({"subscribe": signals or [], "rate_hz": rate_hz}))
            while True:
                if self._in_control and time.monotonic() - self._last_renew >= RENEW_S:
                    self._last_renew = time.monotonic()
                    socket.send(json.dumps({"ping": self._last_renew}))
                message = json.loads(socket.recv())
                if message.get("type") == "error":
                    raise _error(int(message.get("status", 422)), message["message"], message.get("reason"))
                if message.get("type") == "frame":
                    if any({k: e.get(k) for k in lapsed} == lapsed for e in message["events"]):
                        self._in_control = False
                        self.renew()  # the server's own refusal (it says so once), or else ours:
                        raise LeaseLost(409, f"the control lease of client {self.name!r} lapsed at "
                                             f"{message['t']:g} s and the pedal was released", "lease_lapsed")
                    yield message
