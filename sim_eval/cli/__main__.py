"""`python -m sim_eval.cli ...`"""
import sys

from sim_eval.cli import main

sys.exit(main())
