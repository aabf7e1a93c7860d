"""Processing pipeline: every stored session analysed once, its results stored once.

Modules
-------
config     ``TREMOR_PIPELINE_*`` settings (queues, leases, limits, retries, sweep)
leases     claiming a request (one analysis of a session at a time), heartbeats
bundle     materialising a stored session from the data store into a temp bundle dir
service    ``process_request``: claim, materialise, analyse with progress, store
store      the one transaction that writes a run with its windows, summaries, alignment
dispatch   creating requests and sending them (Celery or the embedded executor); the sweep
embedded   the in-process executor used when no broker is configured
hooks      test-only pause points (documented there; inert unless set)
endpoints  reprocess, runs, report, patient history
"""
