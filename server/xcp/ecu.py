"""The ECU behind the XCP slave, on the XCP thread: reads of the memory image, calibration writes (to a
parameter, or to points of a curve or map, which go whole) as the session's `params` command (the one
`PATCH /api/params` posts: the same range check, the same command log, applied at the next ECU task), and
the calibration pages of segment 0: the working page (what the master writes) and the reference page (the
values the run began with). Switching the ECU between them sets the loop's parameters and tables by that
same command and is recorded as a `cal_page` event."""

from __future__ import annotations

import asyncio
import math
from concurrent.futures import Future

import numpy as np

from server.errors import UserInputError
from server.service.errors import Conflict
from server.service.lease import LeaseHeld
from server.service.session import Session
from server.sim.loop import tuning
from server.xcp.codes import (
    PAGE_ECU,
    PAGE_REFERENCE,
    PAGE_WORKING,
    PAGE_XCP,
    Err,
    XcpError,
)
from server.xcp.feed import RowFeed, RunView
from server.xcp.memory import CAL_BASE, EPK_ADDRESS, FLOAT64, MEAS_BASE, MemoryMap

COMMAND_TIMEOUT_S = 10.0
PAGE_NAMES = {PAGE_WORKING: "working", PAGE_REFERENCE: "reference"}


class XcpEcu:
    """See the module docstring; one per XCP server, shared by its connections (all on one event loop)."""

    def __init__(self, session: Session, feed: RowFeed, default_view: Future) -> None:
        self.session = session
        self.feed = feed
        self._default = default_view  # the default truck's view (before any run), made in a thread
        self.ecu_page = PAGE_WORKING
        self.xcp_page = PAGE_WORKING
        self._working: dict[str, float | list] | None = None  # the working page, ECU on the reference
        self._pages_of: str | None = None
        # what this ECU last set, and the feed's copy count then: shown over the feed's older copies
        self._written: tuple[int, dict[str, float | list]] | None = None

    # --- what is there ---------------------------------------------------------------------------------
    async def view(self) -> RunView:
        view = self.feed.view
        if view is None:
            view = await asyncio.wrap_future(self._default)
        if view.run_id != self._pages_of:  # a new run starts on its working page
            self._pages_of, self.ecu_page, self.xcp_page, self._working = view.run_id, PAGE_WORKING, \
                PAGE_WORKING, None
            self._written = None
        return view

    def _live(self, view: RunView) -> bool:
        run = self.session.run
        return view.run_id is not None and run is not None and run.id == view.run_id

    async def loop_params(self, view: RunView) -> dict[str, float | list]:
        """The loop's parameters and tables now: asked of the session while it is paused (a REST change
        between tasks shows at once) or while the feed has no copy yet, else the feed's copy from the latest
        burst, with what this ECU set since (a read after a write shows the write)."""
        if not self._live(view):
            return view.description.reference_values()
        copied, values = self.feed.params_copies, self.feed.params
        if self.session.mode == "paused" or values is None:
            try:
                return await self._post("query", {"what": "params"}, "xcp", control=False)
            except XcpError:
                if values is None:
                    return view.description.reference_values()
        values = dict(values)
        if self._written is not None and copied <= self._written[0]:
            values |= self._written[1]
        return values

    async def _set(self, changed: dict[str, float | list], client: str) -> dict:
        """The session's `params` command for `changed`, remembered until the feed's copy has it."""
        stamp = await self._post("params", {"values": changed}, client)
        self._written = (self.feed.params_copies, changed)  # the copies after this one follow the change
        return stamp

    async def page_params(self, view: RunView, page: int) -> dict[str, float | list]:
        if page == PAGE_REFERENCE:
            return view.description.reference_values()
        if self.ecu_page == PAGE_REFERENCE and self._working is not None:
            return dict(self._working)
        return await self.loop_params(view)

    async def calibration_image(self, view: RunView, page: int) -> bytes:
        """The calibration segment as `page` shows it."""
        return view.memory.calibration_bytes(await self.page_params(view, page))

    async def read(self, ext: int, address: int, size: int) -> bytes:
        """`size` bytes of the image at `address` as the XCP page shows them (ERR_ACCESS_DENIED outside)."""
        if ext != 0:
            raise XcpError(Err.OUT_OF_RANGE, f"address extension {ext}: the image has only extension 0")
        view = await self.view()
        segment = view.memory.segment_of(address, size)
        if segment == "epk":
            return view.memory.epk_bytes[address - EPK_ADDRESS:address - EPK_ADDRESS + size]
        if segment == "cal":
            image = await self.calibration_image(view, self.xcp_page)
            return image[address - CAL_BASE:address - CAL_BASE + size]
        row = self.feed.latest_row
        if row is None or not self._live(view):
            raise XcpError(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE, "no run is active: no signal values yet")
        data = row.astype(FLOAT64).tobytes()
        return data[address - MEAS_BASE:address - MEAS_BASE + size]

    # --- calibration -----------------------------------------------------------------------------------
    async def write(self, ext: int, address: int, data: bytes, client: str) -> None:
        """A DOWNLOAD into the calibration segment: the parameters and the whole tables it touches,
        range-checked as `PATCH /api/params` checks them (ERR_OUT_OF_RANGE, nothing changed), applied through
        the session."""
        if ext != 0:
            raise XcpError(Err.OUT_OF_RANGE, f"address extension {ext}: the image has only extension 0")
        view = await self.view()
        if self.xcp_page == PAGE_REFERENCE:
            raise XcpError(Err.WRITE_PROTECTED, "the reference page is read-only (SET_CAL_PAGE to page 0)")
        memory: MemoryMap = view.memory
        image = await self.calibration_image(view, PAGE_WORKING)
        written = memory.written_values(address, data, image)
        values = {name: checked(name, value) for name, value in written.items()}
        if not self._live(view):
            raise XcpError(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE, "no run is active: start one first")
        if self.ecu_page == PAGE_REFERENCE:
            self._working = {**(self._working or {}), **values}
            return
        current = await self.loop_params(view)
        changed = {name: v for name, v in values.items() if v != current[name]}
        if changed:
            await self._set(changed, client)

    async def set_page(self, mode: int, segment: int, page: int, client: str) -> None:
        if not mode & (PAGE_ECU | PAGE_XCP) or mode & ~(PAGE_ECU | PAGE_XCP | 0x80):
            raise XcpError(Err.MODE_NOT_VALID, "SET_CAL_PAGE mode: 0x01 ECU, 0x02 XCP, 0x80 all segments")
        if segment != 0 and not mode & 0x80:
            raise XcpError(Err.SEGMENT_NOT_VALID, "segment 0 is the only calibration segment")
        if page not in PAGE_NAMES:
            raise XcpError(Err.PAGE_NOT_VALID, "pages are 0 (working) and 1 (reference)")
        view = await self.view()
        if mode & PAGE_ECU and page != self.ecu_page:
            await self._switch_ecu(view, page, client)
        if mode & PAGE_XCP:
            self.xcp_page = page

    def get_page(self, mode: int, segment: int) -> int:
        if mode not in (PAGE_ECU, PAGE_XCP):
            raise XcpError(Err.MODE_NOT_VALID, "GET_CAL_PAGE mode: 0x01 ECU or 0x02 XCP")
        if segment != 0:
            raise XcpError(Err.SEGMENT_NOT_VALID, "segment 0 is the only calibration segment")
        return self.ecu_page if mode == PAGE_ECU else self.xcp_page

    async def copy_page(self, source: tuple[int, int], target: tuple[int, int], client: str) -> None:
        """COPY_CAL_PAGE: only the reference page onto the working page (the working values back to how the
        run began)."""
        if source[0] != 0 or target[0] != 0:
            raise XcpError(Err.SEGMENT_NOT_VALID, "segment 0 is the only calibration segment")
        if target[1] == PAGE_REFERENCE:
            raise XcpError(Err.WRITE_PROTECTED, "the reference page is read-only")
        if (source[1], target[1]) != (PAGE_REFERENCE, PAGE_WORKING):
            raise XcpError(Err.PAGE_NOT_VALID, "COPY_CAL_PAGE copies page 1 (reference) onto 0 (working)")
        view = await self.view()
        if not self._live(view):
            raise XcpError(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE, "no run is active: start one first")
        reference = view.description.reference_values()
        if self.ecu_page == PAGE_REFERENCE:
            self._working = reference
            return
        current = await self.loop_params(view)
        changed = {n: v for n, v in reference.items() if v != current[n]}
        if changed:
            await self._set(changed, client)

    async def _switch_ecu(self, view: RunView, page: int, client: str) -> None:
        if not self._live(view):
            raise XcpError(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE, "no run is active: start one first")
        current = await self.loop_params(view)
        reference = view.description.reference_values()
        target = reference if page == PAGE_REFERENCE else dict(self._working or current)
        changed = {n: v for n, v in target.items() if v != current[n]}
        stamp = await self._set(changed, client) if changed else None
        self._working = current if page == PAGE_REFERENCE else None
        self.ecu_page = page
        detail = (f"ECU on the {PAGE_NAMES[page]} page (XCP client {client}); "
                  + ("; ".join(f"{n} {tuning.change_text(n, current[n], v)}" for n, v in changed.items())
                     or "no value differs"))
        self.feed.record_event(view.run_id, stamp["time_s"] if stamp else None, "cal_page", PAGE_NAMES[page],
                               detail)

    async def _post(self, command: str, body: dict, client: str, control: bool = True):
        """A session command from XCP, its refusals as XCP errors."""
        try:
            future = self.session.submit(command, body, client, control)
            return await asyncio.wait_for(asyncio.wrap_future(future), COMMAND_TIMEOUT_S)
        except LeaseHeld as exc:
            raise XcpError(Err.ACCESS_DENIED, str(exc)) from exc
        except UserInputError as exc:
            raise XcpError(Err.OUT_OF_RANGE, str(exc)) from exc
        except Conflict as exc:
            raise XcpError(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE, str(exc)) from exc
        except TimeoutError as exc:
            raise XcpError(Err.CMD_BUSY, f"no answer from the session in {COMMAND_TIMEOUT_S:g} s") from exc


def checked(name: str, value: float | list) -> float | list:
    """The parameter's value or the table's values if the catalogue's check (what `PATCH /api/params` runs)
    accepts them."""
    try:
        if name in tuning.TABLES_BY_NAME:
            return tuning.check_table(name, value, np.shape(value))
        if not math.isfinite(value):
            raise XcpError(Err.OUT_OF_RANGE, f"{name}: {value!r} is not a finite number")
        return tuning.check_value(name, value)
    except UserInputError as exc:
        raise XcpError(Err.OUT_OF_RANGE, str(exc)) from exc
