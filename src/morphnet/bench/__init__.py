"""Error-against-run-time benchmark suites and the stability report (``morphnet-bench``)."""

from morphnet.bench.report import SuiteReport, markdown_table, write_report

__all__ = ["SuiteReport", "markdown_table", "write_report"]
