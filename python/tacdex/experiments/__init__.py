"""Research probes: offline measurements that say what an input carries before a policy is
trained on it (`python -m tacdex.experiments.<probe> --help`). Speed benchmarks live in
`benches/`; these answer questions about tasks and representations."""
