"""Report: report/README.md (``build`` and its sections ``continuous``, ``tasks``, ``datasize``), the README's
results block (``readme``), the figures (``plotting``), the readers of result files (``results``) and the one
Markdown table writer (``tables``)."""
