"""Training of the open WHAM network: the trainer, synthetic data, CMU retargeting, metrics and the golden
weight generator. Never imported by the capture path; excluded from the extension zip."""
