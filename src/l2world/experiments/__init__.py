"""The experiments' orchestration: stages with declared inputs and outputs (``runner``) and
the completeness checks of the artefacts they write (``outputs``). The demos are built on it."""
