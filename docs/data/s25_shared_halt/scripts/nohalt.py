import runpy, sys
sys.path.insert(0, '/work/s25'); import nohalt_lib  # noqa: the candidate
sys.argv = ['sharing_quality.py'] + sys.argv[1:]
runpy.run_path('/work/main/bench/sharing_quality.py', run_name='__main__')
