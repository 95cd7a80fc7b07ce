import sys
from pathlib import Path

# the suite runs with --import-mode=importlib: make the shared stand-ins (ur_rtde_fakes) importable
sys.path.insert(0, str(Path(__file__).resolve().parent))
