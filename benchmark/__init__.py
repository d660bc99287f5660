"""The experiments behind the paper's tables and figures, and the tools around them (benchmark/README.md).

``benchmark.common`` holds what every runner shares; ``benchmark.paper`` the runners of the paper's tables and
figures, ``benchmark.extras`` those beyond the paper, ``benchmark.investigations`` one-off investigations and
``benchmark.perf`` the performance tools. A package installed with the project (``pip install -e .``), so a runner
runs as ``python benchmark/paper/<runner>.py`` from the checkout's root (or ``python -m benchmark.paper.<runner>``).
"""
