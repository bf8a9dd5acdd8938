"""Figures, result files and the Markdown report of nominal maneuvers, flights and campaigns.

Nothing here knows about the command line: functions take solutions,
simulation results, scenarios and paths.  Every file is written atomically.

* :mod:`zpm.report.figures` — PNG figures of a nominal and of a flight;
* :mod:`zpm.report.campaign_figures` — PNG figures of campaigns;
* :mod:`zpm.report.results` — ``nominal.json`` / ``simulation.json`` content
  and the writers of a result directory;
* :mod:`zpm.report.guidance` — figures of guided flights (variations, momentum);
* :mod:`zpm.report.campaign` — a robustness campaign's figure, ``campaign.json``
  with units, and its one-paragraph summary;
* :mod:`zpm.report.rows` — the report's rows: a nominal, a flight, a campaign;
* :mod:`zpm.report.markdown` — the summary tables and the report.

The writers of :mod:`zpm.files` are handed on here.
"""

from zpm.files import atomic_write_bytes, atomic_write_json, atomic_write_text
from zpm.report.campaign import (
    CampaignFiles,
    campaign_json,
    campaign_paths,
    describe_campaign,
    write_campaign,
)
from zpm.report.campaign_figures import campaign_figures
from zpm.report.figures import flight_figures, nominal_figures
from zpm.report.guidance import guidance_figures
from zpm.report.markdown import render_report, timing_table, write_report
from zpm.report.plotting import FigureLabels
from zpm.report.results import (
    FLIGHT_JSON,
    NOMINAL_JSON,
    FlightFiles,
    FlightProvenance,
    NominalFiles,
    flight_paths,
    guidance_label,
    nominal_json,
    nominal_paths,
    peak_momentum_interpolated,
    peak_momentum_node,
    simulation_json,
    units_of,
    write_flight,
    write_nominal,
)
from zpm.report.rows import (
    CampaignRow,
    FlightRow,
    GuidedRow,
    NominalRow,
    StudyLink,
    campaign_row,
    flight_row,
    guided_row,
    nominal_row,
)

__all__ = [
    "FLIGHT_JSON",
    "NOMINAL_JSON",
    "CampaignFiles",
    "CampaignRow",
    "FigureLabels",
    "FlightFiles",
    "FlightProvenance",
    "FlightRow",
    "GuidedRow",
    "NominalFiles",
    "NominalRow",
    "StudyLink",
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "campaign_figures",
    "campaign_json",
    "campaign_paths",
    "campaign_row",
    "describe_campaign",
    "flight_figures",
    "flight_paths",
    "flight_row",
    "guidance_figures",
    "guidance_label",
    "guided_row",
    "nominal_figures",
    "nominal_json",
    "nominal_paths",
    "nominal_row",
    "peak_momentum_interpolated",
    "peak_momentum_node",
    "render_report",
    "simulation_json",
    "timing_table",
    "units_of",
    "write_campaign",
    "write_flight",
    "write_nominal",
    "write_report",
]
