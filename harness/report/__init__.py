"""Reporting: from stored records to the numbers a paper prints.

Owns the one selection rule (which run set fills which row), statistics over seeds, the
paper's LaTeX tables and the small tables, plots, the experiment plans and the Markdown summary.
Reads records as plain dicts; trains nothing. May import the primitives (and harness.data for
class names); never train, run or cli.
"""
