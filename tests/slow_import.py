"""A module that takes seconds to import: the warm forkserver of the pending-start tests imports it, standing in for
torch (test_job_worker.py)."""

import time

time.sleep(4.0)
