"""Campaigns: matrices of runs and envelope searches (docs/campaigns.md)."""

from hil.campaign.bisect import EnvelopeResult, Probe, bisect_envelope
from hil.campaign.execute import ResultStore, exit_code, run_campaign, summary_table
from hil.campaign.expand import RunSpec, expand
from hil.campaign.model import (
    Campaign,
    CampaignError,
    EnvelopeSpec,
    builtin_campaigns,
    load_campaign,
)

__all__ = [
    "Campaign",
    "CampaignError",
    "EnvelopeResult",
    "EnvelopeSpec",
    "Probe",
    "ResultStore",
    "RunSpec",
    "bisect_envelope",
    "builtin_campaigns",
    "exit_code",
    "expand",
    "load_campaign",
    "run_campaign",
    "summary_table",
]
