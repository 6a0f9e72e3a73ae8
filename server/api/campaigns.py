"""Test campaigns beside the live session: start one (a file's name or its YAML), follow it, stop it, resume
it, read its report; its runs land in the run registry and its progress goes over /ws as `campaign` events."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Path, Request
from fastapi.responses import FileResponse

from server.api.deps import ControlDep
from server.service.campaigns import CAMPAIGN_ID, CampaignJob, CampaignJobs
from server.service.models import CampaignRequest, CampaignResumeRequest, CampaignView

router = APIRouter(tags=["campaigns"])
CampaignId = Annotated[str, Path(pattern=CAMPAIGN_ID.pattern,
                                 description="a campaign id, as GET /api/campaigns lists them")]


def jobs_of(request: Request) -> CampaignJobs:
    return request.app.state.campaigns


JobsDep = Annotated[CampaignJobs, Depends(jobs_of)]


def _view(job: CampaignJob) -> CampaignView:
    return CampaignView(**job.view())


@router.post("/campaigns", response_model=CampaignView, status_code=202,
             summary="Start a campaign (checked first; one at a time)")
def start(body: CampaignRequest, jobs: JobsDep, client: ControlDep):
    """Checks the whole campaign (every run) before any runs, then runs it in the background on `workers`
    Dask worker processes; 409 while another campaign runs."""
    return _view(jobs.submit(body.name, body.yaml, body.workers, body.record))


@router.get("/campaigns", response_model=list[CampaignView], summary="Every campaign, newest first")
def campaigns(jobs: JobsDep):
    return [_view(job) for job in jobs.list()]


@router.get("/campaigns/{campaign_id}", response_model=CampaignView)
def campaign(campaign_id: CampaignId, jobs: JobsDep):
    return _view(jobs.get(campaign_id))


@router.post("/campaigns/{campaign_id}/stop", response_model=CampaignView,
             summary="End the campaign after the runs in flight (the runs made so far are kept)")
def stop(campaign_id: CampaignId, jobs: JobsDep, client: ControlDep):
    return _view(jobs.stop(campaign_id))


@router.post("/campaigns/{campaign_id}/resume", response_model=CampaignView, status_code=202,
             summary="Make the runs an interrupted, stopped or failed campaign lacks (the others are kept)")
def resume(campaign_id: CampaignId, jobs: JobsDep,
           body: Annotated[CampaignResumeRequest | None, Body()] = None):
    """Runs again, in the campaign's folder, only the runs it has no result for (as `hilbench campaign`
    with the same output folder); 409 while a campaign runs or when this one finished."""
    body = body or CampaignResumeRequest()
    return _view(jobs.resume(campaign_id, body.workers, body.record))


@router.get("/campaigns/{campaign_id}/report", response_class=FileResponse,
            summary="The campaign's report.html (failures first, the coverage map, plots)",
            responses={200: {"content": {"text/html": {}}}})
def report(campaign_id: CampaignId, jobs: JobsDep):
    return FileResponse(jobs.report(campaign_id), media_type="text/html")
