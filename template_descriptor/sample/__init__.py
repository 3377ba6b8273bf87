"""Bundled demo sample (made by scripts/make_sample.py from the Watertight benchmark)."""
