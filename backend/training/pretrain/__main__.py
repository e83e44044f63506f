"""`python -m backend.training.pretrain`: see `backend.training.pretrain.loop`."""

from backend.training.pretrain.loop import main

if __name__ == "__main__":
    main()
