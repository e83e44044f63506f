"""`python -m backend.study --suite study2 --data-root datasets/study ...`: run an experiment suite (see --help)."""

from backend.study.experiments import main

if __name__ == "__main__":
    raise SystemExit(main())
