"""Fuzzing harness for every reader of untrusted files (see tests/fuzz/__main__.py for the long mode)."""
