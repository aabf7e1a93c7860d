"""The clinician dashboard.

- :mod:`~app.dashboard.figures`: every Plotly figure, built in Python from the report
  and the history (PSD overlay, displacement, alignment, frequency and amplitude trends);
- :mod:`~app.dashboard.wording`: quality flags, status and failure reasons in words;
- :mod:`~app.dashboard.service` / :mod:`~app.dashboard.repository`: scoped views for
  the pages; :mod:`~app.dashboard.pages`: the pages and ``/static`` (plotly.js's
  vendored bundle, the versioned scripts and styles); :mod:`~app.dashboard.endpoints`:
  ``/api/v1/dashboard``; :mod:`~app.dashboard.figure_endpoints`: ``/api/v1/figures``;
- :mod:`~app.dashboard.demo`: phantom sessions for the embedded default.
"""
