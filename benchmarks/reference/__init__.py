"""The paper's reference implementation for the benchmarks: spyct's build (``build_spyct.py``) and the
paper-style ITER loop around it (``paper_loop.py``)."""
