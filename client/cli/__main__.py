"""`python -m actseg.client.cli ...` is the `actseg` command."""
import sys

from actseg.client.cli.main import main

sys.exit(main())
