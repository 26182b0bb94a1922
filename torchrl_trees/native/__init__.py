"""The compiled side: ``build`` (C sources built on first use, cached and verified), ``rollout``
(+ ``rollout.c``: a tree and a classic-control env in one C loop), ``threads`` (thread pools, CPUs).
Nothing is imported here, so the envs can import ``threads`` without a cycle."""
