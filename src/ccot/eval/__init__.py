"""Evaluation: generate, parse, score, aggregate; baselines, tables and viz read the same rows."""
