"""Formatting of analysis results: tables (terminal/markdown/latex/csv/json), figures, HTML pages."""
