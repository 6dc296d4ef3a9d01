// The station's controls: authority per axis, mode, autonomy, recording, learning, trials
// and the user study. Each control sends one protocol message; what the page shows comes
// back in the state (the server is the truth, the page only asks).

const $ = (id) => document.getElementById(id);

// Modes a study counterbalances (autonomous is no condition of the paper's study).
const STUDY_MODES = ["human-only", "human-sync", "agent-sync"];

export class Controls {
  static HOLD_MS = 700;

  /** @param {object} o  {connection, geo, onError: fn(text)} */
  constructor({ connection, geo }) {
    this.connection = connection;
    this.geo = geo;
    this.axisRows = {};
    // When the person last moved a control: the state does not overwrite it for HOLD_MS (the
    // server's answer is on its way); after that the state shows what the server did, so a
    // refused change springs back.
    this.touched = new WeakMap();
    this.buildAuthority();
    this.wire();
  }

  send(msg) { return this.connection.send(msg); }

  buildAuthority() {
    const box = $("authority");
    box.replaceChildren();
    for (const name of this.geo.names) {
      const row = document.createElement("div");
      row.className = "axis";
      row.innerHTML = `<span class="name">${name}</span>
        <span class="switch op" role="group" aria-label="who drives ${name}">
          <button type="button" class="op" data-who="operator">operator</button>
          <button type="button" class="op" data-who="agent">agent</button></span>
        <input type="range" class="op" min="0" max="1" step="0.05" value="1" aria-label="gamma ${name}">
        <span class="mono gamma">1.00</span>`;
      const [opBtn, agBtn] = row.querySelectorAll("button");
      const slider = row.querySelector("input");
      opBtn.addEventListener("click", () => this.send({ type: "authority", gamma: { [name]: 1 } }));
      agBtn.addEventListener("click", () => this.send({ type: "authority", gamma: { [name]: 0 } }));
      slider.addEventListener("input", () => {
        this.touch(slider);
        row.querySelector(".gamma").textContent = (+slider.value).toFixed(2);
      });
      slider.addEventListener("change", () => this.send({ type: "authority", gamma: { [name]: +slider.value } }));
      box.appendChild(row);
      this.axisRows[name] = { opBtn, agBtn, slider, value: row.querySelector(".gamma") };
    }
  }

  wire() {
    $("mode").addEventListener("change", (e) => { this.touch(e.target); this.send({ type: "mode", mode: e.target.value }); });
    $("autonomy").addEventListener("click", () => this.send({ type: "autonomy", on: !this.autonomous }));
    const actions = {
      "rec-start": ["record", "start"], "rec-stop": ["record", "stop"], "rec-discard": ["record", "discard"],
      "trial-start": ["trial", "start"], "trial-stop": ["trial", "stop"], "trial-reset": ["trial", "reset"],
      "study-next": ["study", "next"], "study-abort": ["study", "abort"],
    };
    for (const [id, [type, action]] of Object.entries(actions)) {
      $(id).addEventListener("click", () => this.send({ type, action }));
    }
    $("learn").addEventListener("click", () => this.send({ type: "learn" }));
    $("study-start").addEventListener("click", () => this.send({
      type: "study", action: "start", subject: $("study-subject").value.trim() || "S01",
      trials: Math.max(1, Math.round(+$("study-trials").value || 1)), modes: STUDY_MODES,
    }));
  }

  touch(el) { this.touched.set(el, performance.now()); }
  settled(el) { return performance.now() - (this.touched.get(el) ?? -Infinity) > Controls.HOLD_MS; }

  /** Watchers see everything and can change nothing. */
  setOperator(isOperator) {
    document.body.classList.toggle("watcher", !isOperator);
    for (const el of document.querySelectorAll(".op")) el.disabled = !isOperator;
  }

  update(s) {
    this.autonomous = !!s.autonomous;
    const modeSel = $("mode");
    if (this.settled(modeSel) && s.mode) modeSel.value = s.mode;
    $("autonomy").textContent = s.autonomous ? "take back control" : "hand over to autonomy";
    $("autonomy").classList.toggle("active", !!s.autonomous);
    for (const [name, row] of Object.entries(this.axisRows)) {
      const g = s.gamma?.[name];
      if (g === undefined) continue;
      row.opBtn.classList.toggle("on", g >= 0.5);
      row.agBtn.classList.toggle("on", g < 0.5);
      if (this.settled(row.slider)) { row.slider.value = g; row.value.textContent = (+g).toFixed(2); }
    }
    $("demos").textContent = s.demos ?? "–";
    $("rec-status").textContent = s.recording ? "● recording" : "";
    $("rec-start").classList.toggle("active", !!s.recording);
    const L = s.learn || {};
    $("learn-progress").value = L.progress ?? 0;
    $("learn-status").textContent = [L.status, L.message].filter(Boolean).join(": ") || "–";
    const T = s.trial || {};
    const last = T.last;
    $("trial-status").textContent = T.running ? `trial ${T.index} running`
      : last ? `last: ${last.mode}, ${last.holes_inserted.length} holes, ${last.collisions} collisions, ` +
               `${Number.isFinite(last.execution_time) ? last.execution_time.toFixed(1) : "–"} s${last.success ? " ✓" : ""}`
      : "no trial yet";
    $("trial-start").classList.toggle("active", !!T.running);
    const st = s.study;
    $("study-status").textContent = !st ? "no study running"
      : st.done ? `subject ${st.subject}: done${st.output ? ` → ${st.output}` : ""}`
      : `subject ${st.subject} · next: ${st.mode}, trial ${st.trial} of ${st.of} · ${st.remaining} left`;
  }
}
