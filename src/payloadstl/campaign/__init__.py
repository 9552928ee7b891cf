"""Campaigns: seeded Monte-Carlo runs on Dask, falsification, and their records.

- :mod:`payloadstl.draws` (below the scenario): the distributions ``--vary`` draws from;
- :mod:`.spec`: what a campaign flies (:class:`CampaignSpec`), checked whole before flying;
- :mod:`.results`: the manifest, results.csv (one writer, whole rows) and the summary;
- :mod:`.runner`: the Dask runner, the lowest-run re-flights and the campaign report;
- :mod:`.falsify`: the search for the lowest robustness.
"""

from __future__ import annotations

from payloadstl.campaign.falsify import FalsifyInterrupted, FalsifyResult, falsify
from payloadstl.campaign.results import RESULT_COLUMNS, CampaignResult, Manifest, wilson
from payloadstl.campaign.runner import keep_lowest, report_campaign, run_campaign, run_one
from payloadstl.campaign.spec import CampaignSpec, validate
from payloadstl.draws import CampaignError, Distribution

__all__ = [
    "RESULT_COLUMNS",
    "CampaignError",
    "CampaignResult",
    "CampaignSpec",
    "Distribution",
    "FalsifyInterrupted",
    "FalsifyResult",
    "Manifest",
    "falsify",
    "keep_lowest",
    "report_campaign",
    "run_campaign",
    "run_one",
    "validate",
    "wilson",
]
