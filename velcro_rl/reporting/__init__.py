"""Reporting: evaluations and training runs -> the paper's tables and figures (``python -m velcro_rl.report``).

- :mod:`~velcro_rl.reporting.inputs`: find and aggregate evaluation JSON and training runs;
- :mod:`~velcro_rl.reporting.tables`: Table I / II in Markdown and LaTeX beside the paper's numbers;
- :mod:`~velcro_rl.reporting.figures`: Fig. 5 and the training curves;
- :mod:`~velcro_rl.reporting.report`: the report folder and the README's generated block;
- :mod:`~velcro_rl.reporting.paper`: the paper's published numbers.
"""
