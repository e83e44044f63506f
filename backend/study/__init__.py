"""backend.study: the experiment study pipeline, a layer above fine-tuning (backend.training) and evaluation.

    suite          the suites' definition: rows (`Variant`), `SuiteConfig`, the named `SUITES`, what one cell is
    plans          each domain's CKA report and rank plans (cached in <out>/cka/)
    stages         the stages around the cells: the pilot's budget, the lr stage, kept adapters, which blocks moved
    experiments    runs a suite in this process; the command line (`python -m backend.study`)
    cell_config    the light configs of the `experiment_*` job kinds; cell_job: their run functions
    estimate       `--dry-run`: the cells and their measured device hours
    pilot          the learning-curve pilot that chooses a study's budget (`python -m backend.study.pilot`)
    tables, findings, rank_findings, cell_scores, statistics: the tables, their tests and the written findings
    paper_suite    the paper's design on the published benchmarks; suite_progress: progress of a suite's jobs

The job queue that runs cells on workers or Ray is a layer above (`backend.jobs.suite_driver`), started by
`python -m backend.study --workers N`.
"""
