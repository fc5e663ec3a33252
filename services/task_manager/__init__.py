"""Task manager service. Public for tools that watch a running one (the chaos audit): where its
result journal is and which results it holds that the store has not acknowledged yet."""
from .journal import journal_path, unstored_in

__all__ = ["journal_path", "unstored_in"]
