import os
import sys

from adapters.process import ONE_THREAD

os.environ.update(ONE_THREAD)      # before numpy loads its BLAS: one thread, the same digits however it runs

from .cli import main  # noqa: E402

sys.exit(main())
