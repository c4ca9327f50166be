import sys

from mimika._entry import main

sys.exit(main())
