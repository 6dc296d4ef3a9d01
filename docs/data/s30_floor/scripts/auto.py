"""The case with autonomy from half-way for SETTING:SEED ...: the clock at the switch and after it, the DMP's
state, the slave and the mean path there, holes and collisions. usage: auto.py AUTONOMOUS_MATCH|none SETTING:SEED ..."""
import sys, json
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[4] / "bench"))
import numpy as np
import sharing_quality as Q
from teleprim.sim.session import run_session
from teleprim.sharing import agents as A
tol = None if sys.argv[1] == "none" else float(sys.argv[1])
orig = A.AgentSynchronized.set_autonomous
def sa(self, autonomous):
    before = self.s
    orig(self, autonomous)
    if autonomous:
        m = self.model.envelope_on(np.array([self.s]))[:, 0, 0]
        print(f"   switch: s {before/(2*np.pi):.4f} -> {self.s/(2*np.pi):.4f} x_dmp {np.round(self.x,1)} slave {np.round(self._last,1)} mean {np.round(m,1)} thr {self.tracking_threshold}")
A.AgentSynchronized.set_autonomous = sa
for spec in sys.argv[2:]:
    setting, seed = spec.split(":")
    seed = int(seed)
    ds, model, op, prog = Q.make_case_data(setting, seed)
    axes, speed, auto = Q.CASES[3]
    operator, sp = Q.make_operator('replay', ds, model, op, axes, speed, seed)
    r = run_session(model, 'agent-sync', ds.rig, operator, axes, autonomous_after=auto, agent_options={'autonomous_match': tol})
    m = r.metrics()
    print(setting, seed, m['holes_inserted'], m['collisions'], m['success'])
