"""What a study shows a reader: the Monte-Carlo report folder (``report``), the report section
of every analysis result (``sections``: ``report_section``, ``Section``) and matplotlib figures
(``plotting``, imported lazily)."""

from jaxsmc.reporting.sections import Section, report_section

__all__ = ["Section", "report_section"]
