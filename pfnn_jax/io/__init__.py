"""I/O corner: weight export/import (the math layers never import this)."""
