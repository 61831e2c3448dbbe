"""rockar_tools: the rockar command line, benches, evaluations, demo, reports and the test runner (not the runtime)."""
