"""End to end: the session runner, batches, evaluation against the truth, reports, the demo."""
