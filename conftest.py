"""Loaded first by every pytest run of the workspace.

With --import-mode=importlib pytest names omniguide_localization/test/test_x.py
"omniguide_localization.test.test_x" and, when "omniguide_localization" is not imported yet, puts a
stand-in module of that name into sys.modules: a later ``import omniguide_localization.common`` (a
test using the node package's message builders) then fails. Importing the installed node packages
here, before collection, keeps those names bound to the real packages.
"""
import importlib

for _package in ("omniguide_sim", "omniguide_fpga_bridge", "omniguide_control", "omniguide_localization"):
    try:
        importlib.import_module(_package)
    except ImportError:   # not built yet: the tests that need it say so themselves
        pass
