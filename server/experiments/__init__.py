"""The paper's experiments as files: the summary metrics of the runs (``summary``), their figures (``figures``)
and the report beside the paper's tables (``report``). Imports ``sim``, ``control`` and ``records``."""
