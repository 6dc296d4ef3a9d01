import sys, runpy
sys.path.insert(0, '/work/s24')
import cross_lib  # noqa
sys.argv = [sys.argv[1]] + sys.argv[2:]
runpy.run_path(sys.argv[0], run_name="__main__")
