import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))  # for the gassom_planted.py / gassom_reference.py helpers
torch.set_num_threads(1)
