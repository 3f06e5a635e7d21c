"""glTF 2.0: a deterministic document builder (``buffers``) and the rigged writer (``writer``)."""
