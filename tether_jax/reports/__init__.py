"""Generated documents: the reproduction report (docs/reproduction.md, the README's table)
and the tuning report (docs/tuning.md).  They take data and library objects, never
command-line arguments; the CLI builds those from its options."""

from . import reproduction, tuning_doc
from .reproduction import format_summary, reproduce, run_preset

__all__ = ["format_summary", "reproduce", "reproduction", "run_preset", "tuning_doc"]
