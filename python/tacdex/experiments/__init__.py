"""Research probes: measurements that say what an input carries, where a decision is lost
and how two settings compare in closed loop (`python -m tacdex.experiments.<name> --help`).
`closed_loop` trains one configuration and evaluates it with the bench's evaluation
(`tacdex.bench.rollout`); most of `results/` was made by it. Speed benchmarks live in
`benches/`; these answer questions about tasks and representations."""
