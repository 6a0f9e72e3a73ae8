"""The viewers beside the service, as `hilbench serve` sets them up: the Rerun stream (`--rerun
serve|spawn|save:DIR|off`) and the viser scene, on loopback unless `--viz-public` says otherwise.

Neither Rerun's gRPC server and web viewer nor viser have authentication of their own, so they listen on
127.0.0.1 even when the service is bound wider with a token; `--viz-public` binds them to the service's
host too, with a warning.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from server.service.session import Session
from server.viz.config import VizConfig
from server.viz.rerun_server import RerunProcess, start_native_viewer, start_web_server, url_host
from server.viz.run_recording import RerunTarget
from server.viz.scene import Scenery, SceneServer, scenery_of
from server.viz.stream import RerunStream

VIEWER_NAMES = ("rerun", "rerun_grpc", "viser")  # as /api/state's `viewers` names them


@dataclass
class Viewers:
    """The running viewers (see the module docstring) and their URLs for /api/state."""

    config: VizConfig
    stream: RerunStream | None = None
    rerun: RerunProcess | None = None
    scene: SceneServer | None = None
    session: Session | None = None  # the one attached to
    urls: dict[str, str | None] = field(default_factory=lambda: dict.fromkeys(VIEWER_NAMES))

    @property
    def sinks(self) -> tuple:
        return (self.stream,) if self.stream is not None else ()

    def attach(self, session: Session) -> None:
        """Start the scene on the session's frames and tell the session where the viewers are."""
        self.session = session
        if self.config.viser:
            self.scene = SceneServer(session.hub, session_scenery(session), session_injectors_off(session),
                                     host=self.config.bind)
            self.urls["viser"] = f"http://{url_host(self.config.bind)}:{self.scene.port}/"
        session.viewers.update(self.urls)

    def close(self) -> None:
        """Stop the scene, close the stream (its reference processes too), end the rerun program; again
        does nothing."""
        scene, stream, rerun = self.scene, self.stream, self.rerun
        self.scene = self.stream = self.rerun = None
        if scene is not None:
            scene.stop()
        if stream is not None:
            stream.close()
        if rerun is not None:
            rerun.stop()


def start_viewers(config: VizConfig, log_dir: Path) -> Viewers:
    """Start the Rerun side per config.rerun (the scene starts with `attach`)."""
    viewers = Viewers(config)
    if config.rerun == "off":
        return viewers
    if config.save_dir is not None:
        target = RerunTarget(save_dir=config.save_dir)
    else:
        log_dir.mkdir(parents=True, exist_ok=True)
        if config.rerun == "serve":
            viewers.rerun = start_web_server(config.bind, config.rerun_memory_limit, log_dir)
        else:
            viewers.rerun = start_native_viewer(config.rerun_memory_limit, log_dir)
        viewers.urls["rerun"] = viewers.rerun.viewer_url
        viewers.urls["rerun_grpc"] = viewers.rerun.grpc_url
        target = RerunTarget(grpc_url=viewers.rerun.grpc_url)
    viewers.stream = RerunStream(target, live_reference=config.live_reference)
    return viewers


def session_scenery(session: Session):
    """The scenery of the session's present run, if it is `run_id` (read from its loop's model parts,
    which do not change while it runs)."""
    def scenery(run_id: str) -> Scenery | None:
        run = session.run
        if run is None or run.id != run_id:
            return None
        profile = run.setup.profile
        return scenery_of(run.loop, profile.cycle if profile is not None else None)

    return scenery


def session_injectors_off(session: Session):
    """The cylinders whose injector is switched off in the session's present run."""
    def injectors_off(run_id: str) -> frozenset[int]:
        run = session.run
        if run is None or run.id != run_id:
            return frozenset()
        faults = dict(run.faults)  # one C-level copy: the session thread may change it meanwhile
        return frozenset(int(f.target[3:]) for f in faults.values()
                         if f.kind == "injector_off" and f.target.startswith("cyl"))

    return injectors_off
