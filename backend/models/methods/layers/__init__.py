"""The torch modules of the methods PEFT lacks (imported by their method files' hooks only; the registry's discovery
skips this package, so importing the registry never loads torch)."""
