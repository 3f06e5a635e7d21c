"""Generator of the embedded default model in ``sample_assets/`` (see ``generate.py``)."""
