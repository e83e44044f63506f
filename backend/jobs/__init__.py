"""The job queue: a persistent SQLite store, local worker processes and a Ray executor.

Fine-tuning and CKA analysis take minutes on a GPU and hours on a laptop. The studio submits them here;
a worker process (never the UI process) runs each job in its own child process, writes progress, metrics
and logs into the workspace's store, honours cancel, and checkpoints so that a job whose worker died is
re-queued (after its heartbeat expired) and resumes. Everything survives a restart.

Store
    `<workspace>/jobs.sqlite3` (WAL). States: queued -> running -> succeeded | failed | cancelled (running ->
    queued when a worker dies, up to `max_attempts` runs). Each job's files live in
    `<workspace>/runs/job-<id>/`: `checkpoint/` (stable across retries), `logs/attempt-<n>.log` (full
    stdout/stderr of each attempt) and whatever the job writes.

Python API (`JobQueue` facade and one-call functions, all in `backend.jobs.client`)
    queue = JobQueue("sessions")
    job_id = queue.submit("sleep", {"seconds": 5, "steps": 10}, priority=0, resources={"num_gpus": 0})
    queue.status(job_id) -> JobStatus          queue.list(states=["running"]) -> [JobStatus]
    queue.cancel(job_id) -> JobStatus          queue.wait(job_id, timeout=60) -> JobStatus
    queue.metrics(job_id, name="loss", after=last_seq) -> [MetricPoint]   (live curve)
    queue.log_tail(job_id, lines=200) -> [str] queue.watch(job_id) -> iterator of JobStatus changes
    queue.subscribe(job_id, callback) -> Subscription (callback from a thread; .close())
    queue.workers() -> [WorkerInfo]            queue.start_worker(concurrency=1) -> WorkerProcess (.stop())
    submit_job(kind, config, *, priority=0, workspace=...), job(id), jobs(), cancel_job(id), subscribe(id, cb)
    start_worker_process(workspace, *, concurrency=1, ...) -> WorkerProcess: the studio's worker subprocess.

Command line (every command takes --workspace, default "sessions")
    python -m backend.jobs submit KIND --config JSON [--priority P] [--resources JSON] [--max-attempts N]
                                                   prints the new job id
    python -m backend.jobs status ID [--json]      the JobStatus (as JSON with --json)
    python -m backend.jobs cancel ID
    python -m backend.jobs list [--state S]... [--limit N] [--json]
    python -m backend.jobs log ID [--lines N]
    python -m backend.jobs kinds
    python -m backend.jobs.worker --workspace sessions [--concurrency N] [--heartbeat-timeout 30]
        [--poll-interval 0.1] [--cancel-grace 3] [--executor local|ray] [--ray-address ADDR]
        [--data-root DIR]... [--model-root DIR]... [--out-root DIR]...   (what its jobs may read / write)
        [--exit-with-parent PID]     (also: python -m backend.jobs worker ...)
    User errors (unknown kind, bad config field, unknown id) print "error: ..." and exit with status 2.

Job kinds (`backend.jobs.kinds`)
    A kind is a name, a config dataclass and a run function, registered by dotted path in one line of
    `kinds._BUILTIN_KINDS`:
        JobKind("finetune", "backend.training.config:FinetuneConfig", "backend.training.job:run_finetune",
                "fine-tune an adapter", resumable=True)
    The config class lives in a light module (no torch at import): it is imported at submit time to
    validate the config (`__post_init__` raising ValueError; `from_dict`/`to_dict` when defined, else its
    fields); unknown fields and bad values are refused before anything is stored. The run function
    `run(config, ctx) -> dict` is imported only inside the job's child process (or Ray task). Its dict
    (JSON) is the job's result. `ctx` (`backend.jobs.context.JobContext`) offers:
        ctx.progress(fraction, *, step=None, message="")   raises `Cancelled` once cancel was requested
        ctx.metric(name, value, *, step)                  ctx.log(text)   (stdout/stderr are captured too)
        ctx.checkpoint_dir, ctx.run_dir                   ctx.add_artifact(path) (inside the workspace)
        ctx.dataset_path(p) (under --data-root)           ctx.output_path(folder, name) / ctx.out_dir(p) (checked)
        ctx.cancelled() -> bool, ctx.raise_if_cancelled() ctx.attempt (1, 2, ...), ctx.job_id
    Let `Cancelled` propagate; any other exception fails the job with its traceback in the log; a crash
    of the process (segfault, OOM kill) fails only that job.

    Built-in kind `sleep` (diagnostic, `backend.jobs.sleep`): {"seconds": float, "steps": int} sleeps in
    steps with progress, a "loss" metric and a checkpoint it resumes from. Diagnostic-only options for
    the failure paths: "fail_at_step": k (raises), "crash_at_step": k with "crash": "segfault" | "kill" |
    "exit" and optionally "crash_on_attempts": [1].

    Built-in kinds `experiment_plans` (one domain's CKA plans), `experiment_lr` (one lr-stage trial),
    `experiment_cell` (one suite cell; all three `backend.study.cell_job`) and `grasp_shard` (one
    (scenario, model, seed) of a grasping evaluation; `backend.grasping.sharded`) are what the drivers submit:
    `python -m backend.jobs.suite_driver` (= `python -m backend.study --workers N`) and
    `python -m backend.grasping --executor local|ray`. Both start their own workers (`backend.jobs.pool`).

Executors
    local (default): one child process per attempt in its own process group; it dies with its worker
    (PR_SET_PDEATHSIG + watchdog); cancel is cooperative, then the group is killed after --cancel-grace s.
    ray (`backend.jobs.ray_executor`, optional extra `ray`): each attempt is a Ray task reserving the
    job's `resources` (num_cpus, num_gpus, memory_gb); progress, metrics, logs and results are relayed
    into the same store, so the studio does not care where a job ran. On a multi-node cluster the
    workspace must be on a filesystem every node mounts at the same path (checkpoints and artifacts).
"""

from backend.jobs.client import JobQueue, Subscription, cancel_job, job, jobs, submit_job, subscribe
from backend.jobs.context import Cancelled, JobContext
from backend.jobs.kinds import JobKind, get_kind, kind_names, register_kind
from backend.jobs.launcher import WorkerProcess, start_worker_process
from backend.jobs.spec import JobSpec, JobState, JobStatus, Resources
from backend.jobs.store import JobStore, MetricPoint, WorkerInfo

__all__ = [
    "JobQueue",
    "Subscription",
    "submit_job",
    "job",
    "jobs",
    "cancel_job",
    "subscribe",
    "Cancelled",
    "JobContext",
    "JobKind",
    "get_kind",
    "kind_names",
    "register_kind",
    "WorkerProcess",
    "start_worker_process",
    "JobSpec",
    "JobState",
    "JobStatus",
    "Resources",
    "JobStore",
    "MetricPoint",
    "WorkerInfo",
]
