"""The shipped experiment configs, installed as the ``piloc_configs`` package data."""
