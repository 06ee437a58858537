// The panel's Teach card: Record, Play and Poses (docs/teach.md, docs/web.md).
// It adds one card to the page and talks to the rest of the panel only
// through window.halfstepPanel (panel.js): send(), onSend(), onStatus(),
// onStopAll().
//
// Record keeps each command the panel sends (jogs, nudges, console lines,
// buttons, go-to-pose) with its time since Record was pressed, as a script
// in halfstep simulate's format. A jog is kept as the move it made: the
// counter is read (I!!) just before it starts and after it stops (until two
// readings agree), and
// the jog becomes one `M!D!m,R,H,<half-steps>,<period>` at its start, so a
// replay ends exactly where the recording did, whatever the timing of the
// release. STOP ALL is not recorded.
//
// Play follows halfstep play's rules: each line is sent at its time after the
// start; a line answered ERR stops the play and every motor (unless "keep
// going"); Stop, STOP ALL or Escape, or a lost connection stop it too.
(() => {
  'use strict';

  const panel = window.halfstepPanel;
  if (!panel || !panel.send) return;

  const STOP = 'C!W!A,N,H,0,1'; // every motor still, the chain empty
  const SLICE_MS = 100; // the progress bar's refresh while waiting for a line
  const SETTLE_MS = 150; // between two readings of a jogged motor's counter after its stop
  const SETTLE_TRIES = 20;
  const SECONDS = /^(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)$/;
  const COUNTERS = /^OK 0:(-?\d+) 1:(-?\d+) 2:(-?\d+) 3:(-?\d+) 4:(-?\d+) 5:(-?\d+)$/;
  const JOG = /^M!D!([0-5]),([LRN]),U,0,([0-9.]+)$/;

  const $ = (id) => document.getElementById(id);
  const el = (tag, attributes, text) => {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attributes || {})) node.setAttribute(key, value);
    if (text !== undefined) node.textContent = text;
    return node;
  };

  function counters(reply) {
    const match = reply === null ? null : COUNTERS.exec(reply);
    return match ? match.slice(1).map(Number) : null;
  }

  // Reads the counters; resolves with the six of them, or null.
  function readCounters(source) {
    return new Promise((resolve) => {
      if (!panel.send('I!!', source, (reply) => resolve(counters(reply)))) resolve(null);
    });
  }

  // -- the card --------------------------------------------------------------

  function buildCard() {
    const card = el('section', { class: 'card teach', id: 'teach', 'aria-labelledby': 'teach-title' });
    card.innerHTML = `
      <h2 id="teach-title">Teach</h2>
      <div class="teach-row" aria-label="record">
        <button id="record" type="button" class="teach-btn" aria-pressed="false">● Record</button>
        <span id="record-state" class="muted" role="status">not recording</span>
        <button id="record-download" type="button" class="teach-btn" disabled>Download script</button>
        <button id="record-clear" type="button" class="teach-btn" disabled>Clear</button>
      </div>
      <div class="teach-row" aria-label="play">
        <label class="teach-file">Script <input id="play-file" type="file" accept=".script,.txt,text/plain"></label>
        <button id="play" type="button" class="control teach-btn">▶ Play</button>
        <button id="play-stop" type="button" class="teach-btn" disabled>■ Stop</button>
        <label class="check"><input id="play-keep-going" type="checkbox"> keep going after ERR</label>
      </div>
      <div class="teach-row">
        <progress id="play-progress" max="1" value="0" aria-label="play progress"></progress>
        <span id="play-state" class="muted" role="status">no script loaded</span>
      </div>
      <h3>Poses</h3>
      <form id="pose-form" class="teach-row" autocomplete="off">
        <label for="pose-name" class="visually-hidden">pose name</label>
        <input id="pose-name" type="text" placeholder="name, e.g. pick" pattern="[A-Za-z0-9_\\-]{1,40}" maxlength="40" spellcheck="false">
        <button id="pose-save" type="submit" class="control teach-btn">Save pose</button>
        <span id="pose-state" class="muted" role="status"></span>
      </form>
      <ul id="pose-list" class="pose-list"></ul>
      <p id="pose-file" class="note"></p>`;
    const main = document.querySelector('main') || document.body;
    main.append(card);
  }

  // -- recording -------------------------------------------------------------

  let recording = null; // {start, lines: [{t, command}], jogs: Map(motor -> line)}
  let recorded = []; // the lines of the last recording, once stopped

  function seconds(ms) {
    return (ms / 1000).toFixed(3);
  }

  function recordedLines() {
    return (recording ? recording.lines : recorded).filter((line) => line.command !== null);
  }

  function showRecording() {
    const lines = recordedLines();
    const state = $('record-state');
    if (recording) {
      state.textContent = `recording: ${lines.length} line${lines.length === 1 ? '' : 's'}, ${seconds(performance.now() - recording.start)} s`;
    } else {
      state.textContent = lines.length ? `${lines.length} line${lines.length === 1 ? '' : 's'} recorded` : 'not recording';
    }
    $('record-download').disabled = recording !== null || lines.length === 0;
    $('record-clear').disabled = recording !== null || lines.length === 0;
  }

  function toggleRecord() {
    const button = $('record');
    if (recording) {
      recorded = recording.lines;
      recording = null;
      button.textContent = '● Record';
      button.setAttribute('aria-pressed', 'false');
      button.classList.remove('recording');
    } else {
      recording = { start: performance.now(), lines: [], jogs: new Map() };
      recorded = [];
      button.textContent = '■ Stop recording';
      button.setAttribute('aria-pressed', 'true');
      button.classList.add('recording');
    }
    showRecording();
  }

  // Called by the panel just before each command goes out.
  function onSend(command, source) {
    const rec = recording;
    if (!rec || source === 'play' || source === 'record' || source === 'stop' || source === 'teach') return;
    const t = performance.now() - rec.start;
    const jog = source === 'jog' ? JOG.exec(command) : null;
    if (!jog) {
      rec.lines.push({ t, command });
      showRecording();
      return;
    }
    const motor = Number(jog[1]);
    if (jog[2] !== 'N') {
      // The counter before the jog: read now, so it goes out just before it.
      const line = { t, command: null, motor, dir: jog[2], period: jog[3], before: null, after: null };
      rec.lines.push(line);
      rec.jogs.set(motor, line);
      readCounters('record').then((c) => {
        line.before = c ? c[motor] : null;
        settleJog(line);
      });
    } else {
      const line = rec.jogs.get(motor);
      if (!line) return;
      rec.jogs.delete(motor);
      // After the stop has gone out (this runs once the current send is over),
      // until the count stays put: on a busy machine the server may correct
      // it a moment later with the steps the motor really made.
      queueMicrotask(() => settledCounter(motor).then((after) => {
        line.after = after;
        settleJog(line);
      }));
    }
  }

  // The motor's counter once two readings SETTLE_MS apart agree (null if none can be read).
  async function settledCounter(motor) {
    let last = null;
    for (let tries = 0; tries < SETTLE_TRIES; tries += 1) {
      const c = await readCounters('record');
      if (c === null) return null;
      if (c[motor] === last) return last;
      last = c[motor];
      await new Promise((resolve) => setTimeout(resolve, SETTLE_MS));
    }
    return last;
  }

  function settleJog(line) {
    if (line.before === null || line.after === null) return;
    const steps = Math.abs(line.after - line.before);
    if (steps > 0) line.command = `M!D!${line.motor},${line.after > line.before ? 'R' : 'L'},H,${steps},${line.period}`;
    else line.dropped = true;
    showRecording();
  }

  function scriptText() {
    const header = [
      `# recorded in the halfstep panel, ${new Date().toISOString()}`,
      '# play it: halfstep play FILE; draw it: halfstep simulate --plot FILE.svg FILE',
    ];
    return header.concat(recordedLines().map((line) => `${seconds(line.t)} ${line.command}`)).join('\n') + '\n';
  }

  function download() {
    const blob = new Blob([scriptText()], { type: 'text/plain' });
    const link = el('a', { href: URL.createObjectURL(blob), download: 'halfstep-recording.script' });
    document.body.append(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(link.href), 10_000);
  }

  // -- the script format (halfstep simulate's, docs/simulate.md) -------------

  function parseScript(text) {
    const lines = [];
    let last = 0;
    text.split('\n').forEach((raw, index) => {
      const number = index + 1;
      const body = raw.split('#', 1)[0].replace(/^[ \t\r\f\v]+|[ \t\r\f\v]+$/g, '');
      if (!body) return;
      const parts = /^(\S+)[ \t\f\v]+(.+)$/.exec(body);
      if (!parts) throw new Error(`line ${number}: expected '<seconds> <command>', got '${body}'`);
      if (!SECONDS.test(parts[1])) throw new Error(`line ${number}: time must be plain decimal seconds (like 0.25), got '${parts[1]}'`);
      const t = Number(parts[1]) * 1000;
      if (t < last) throw new Error(`line ${number}: time ${parts[1]} is earlier than the line before; times must not decrease`);
      last = t;
      lines.push({ number, t, command: parts[2] });
    });
    return lines;
  }

  // -- playing ---------------------------------------------------------------

  let script = null; // {name, lines}
  let play = null; // {script, start, index, waiting, timer, keepGoing, total, sent: [line], rejected}
  let playedName = null; // the script of the last play

  function setPlayState(text) {
    $('play-state').textContent = text;
  }

  function loadFile() {
    const file = $('play-file').files[0];
    script = null;
    if (!file) {
      setPlayState('no script loaded');
      return;
    }
    file.text().then((text) => {
      try {
        const lines = parseScript(text);
        script = { name: file.name, lines };
        const total = lines.length ? lines[lines.length - 1].t : 0;
        setPlayState(`${file.name}: ${lines.length} lines, ${seconds(total)} s`);
      } catch (error) {
        setPlayState(`${file.name}: ${error.message}`);
      }
    });
  }

  function startPlay() {
    if (play) return;
    if (!script) {
      setPlayState('choose a script file first');
      return;
    }
    if (!script.lines.length) {
      setPlayState(`${script.name}: no command in it`);
      return;
    }
    const total = script.lines[script.lines.length - 1].t;
    play = { script, start: performance.now(), index: 0, waiting: false, timer: null, keepGoing: $('play-keep-going').checked, total, sent: [], rejected: false };
    $('play-file').disabled = true;
    $('play-progress').max = Math.max(total, 1);
    $('play').disabled = true;
    $('play-stop').disabled = false;
    document.body.classList.add('playing');
    tick();
  }

  function progress() {
    const elapsed = Math.min(performance.now() - play.start, play.total);
    $('play-progress').value = elapsed;
    setPlayState(`${play.index} of ${play.script.lines.length} lines sent · ${seconds(elapsed)} / ${seconds(play.total)} s · ${seconds(play.total - elapsed)} s left`);
  }

  function tick() {
    if (!play) return;
    play.timer = null;
    const lines = play.script.lines;
    while (!play.waiting && play.index < lines.length && lines[play.index].t <= performance.now() - play.start) {
      sendLine(lines[play.index]);
      play.index += 1;
    }
    if (!play) return;
    progress();
    if (play.index >= lines.length) {
      if (!play.waiting) finishPlay(play.rejected ? 'played, with ERR replies' : 'played');
      return;
    }
    if (!play.waiting) {
      const wait = lines[play.index].t - (performance.now() - play.start);
      play.timer = setTimeout(tick, Math.max(0, Math.min(wait, SLICE_MS)));
    }
  }

  function sendLine(line) {
    const current = play;
    current.sent.push(line);
    // Without "keep going", one line at a time, so nothing goes out past an ERR.
    if (!current.keepGoing) current.waiting = true;
    const sent = panel.send(line.command, 'play', (reply) => {
      if (play !== current) return;
      if (reply === null) {
        stopPlay(`stopped: the connection was lost at line ${line.number}`, false);
        return;
      }
      if (reply.startsWith('ERR')) {
        current.rejected = true;
        if (!current.keepGoing) {
          stopPlay(`stopped: line ${line.number} answered ${reply}; every motor stopped`, true);
          return;
        }
      }
      if (current.waiting) {
        current.waiting = false;
        tick();
      } else if (current.index >= current.script.lines.length && line === current.sent[current.sent.length - 1]) {
        finishPlay(current.rejected ? 'played, with ERR replies' : 'played');
      }
    });
    if (!sent) stopPlay('stopped: not connected', false);
  }

  function endPlay(text) {
    if (play.timer !== null) clearTimeout(play.timer);
    playedName = play.script.name;
    play = null;
    $('play-file').disabled = false;
    $('play').disabled = false;
    $('play-stop').disabled = true;
    document.body.classList.remove('playing');
    setPlayState(text);
    showScriptLine(null);
  }

  function finishPlay(text) {
    if (!play) return;
    $('play-progress').value = $('play-progress').max;
    endPlay(`${play.script.name}: ${text}`);
  }

  // Stops the play; with `motors`, every motor too (the chain left empty).
  function stopPlay(text, motors) {
    if (!play) return;
    endPlay(text);
    if (motors) panel.send(STOP, 'teach');
  }

  // -- the chain view: which line of the script is running --------------------

  let shownLine = null; // the script line whose set is the current set
  let shownIndex = null; // that set's index

  function normal(instruction) {
    const f = instruction.split(',');
    if (f.length !== 5) return instruction;
    return [f[0], f[1], f[2], String(Number(f[3])), String(Number(f[4]))].join(',');
  }

  function setOf(command) {
    const match = /^[CAM]![WND]!(.+)$/.exec(command);
    return match ? match[1].split('|').map(normal) : null;
  }

  function onStatus(status) {
    if (!play) {
      showScriptLine(null);
      return;
    }
    if (status.current === null) {
      hideScriptLine();
      return;
    }
    const running = new Set(status.current.instructions.map((i) => normal(i.text)));
    const sent = play.sent;
    const from = shownLine === null ? 0 : sent.indexOf(shownLine) + 1;
    for (let k = from; k < sent.length; k += 1) {
      const set = setOf(sent[k].command);
      // the same set: only a merge (M) changes which line it runs
      if (status.current.index === shownIndex && !sent[k].command.startsWith('M!')) continue;
      if (set && set.every((i) => running.has(i))) {
        shownLine = sent[k];
        shownIndex = status.current.index;
        break;
      }
    }
    showScriptLine(shownLine);
  }

  function hideScriptLine() {
    const tag = $('script-line');
    if (tag) tag.remove();
  }

  function showScriptLine(line) {
    if (line === null) {
      shownLine = null;
      shownIndex = null;
      hideScriptLine();
      return;
    }
    const current = $('current');
    if (!current) return;
    let tag = $('script-line');
    if (!tag || tag.parentNode !== current) {
      tag = el('p', { id: 'script-line', class: 'script-line' });
      current.prepend(tag);
    }
    tag.replaceChildren(`▶ ${play ? play.script.name : playedName} line ${line.number}: `, el('code', {}, line.command));
  }

  // -- poses -----------------------------------------------------------------

  function setPoseState(text) {
    $('pose-state').textContent = text;
  }

  async function request(method, path, body) {
    const options = { method, headers: {} };
    if (body !== undefined) {
      options.headers['Content-Type'] = 'application/json';
      options.body = JSON.stringify(body);
    }
    const response = await fetch(path, options);
    const data = await response.json().catch(() => ({ error: `HTTP ${response.status}` }));
    if (!response.ok) throw new Error(data.error || `HTTP ${response.status}`);
    return data;
  }

  async function loadPoses() {
    const list = $('pose-list');
    try {
      const data = await request('GET', '/poses');
      list.replaceChildren();
      $('pose-file').textContent = `in ${data.file}`;
      if (!data.poses.length) list.append(el('li', { class: 'muted' }, 'no poses yet: jog the arm somewhere, name it, Save pose'));
      for (const pose of data.poses) list.append(poseItem(pose));
    } catch (error) {
      $('pose-file').textContent = `poses unavailable: ${error.message}`;
    }
  }

  function poseItem(pose) {
    const item = el('li', { 'data-pose': pose.name });
    const go = el('button', { type: 'button', class: 'control teach-btn', title: 'every motor there, all arriving together' }, 'Go');
    const full = el('button', { type: 'button', class: 'control teach-btn', title: 'every motor there at full speed' }, 'Go full speed');
    const remove = el('button', { type: 'button', class: 'teach-btn', title: `delete ${pose.name}`, 'aria-label': `delete pose ${pose.name}` }, '×');
    go.dataset.speed = 'together';
    full.dataset.speed = 'full';
    for (const button of [go, full]) {
      button.disabled = !panel.connected();
      button.addEventListener('click', () => goTo(pose.name, button.dataset.speed));
    }
    remove.addEventListener('click', async () => {
      try {
        await request('DELETE', `/poses/${encodeURIComponent(pose.name)}`);
        setPoseState(`deleted ${pose.name}`);
      } catch (error) {
        setPoseState(error.message);
      }
      loadPoses();
    });
    item.append(el('span', { class: 'pose-name' }, pose.name), el('code', { class: 'pose-counters' }, pose.counters.map((c, m) => `${m}:${c}`).join(' ')), go, full, remove);
    return item;
  }

  async function savePose(event) {
    event.preventDefault();
    const name = $('pose-name').value.trim();
    if (!/^[A-Za-z0-9_-]{1,40}$/.test(name)) {
      setPoseState('a name is 1 to 40 letters, digits, - or _');
      return;
    }
    const now = await readCounters('teach');
    if (now === null) {
      setPoseState('could not read the counters');
      return;
    }
    try {
      await request('PUT', `/poses/${encodeURIComponent(name)}`, { counters: now });
      setPoseState(`saved ${name}`);
      $('pose-name').value = '';
    } catch (error) {
      setPoseState(error.message);
    }
    loadPoses();
  }

  async function goTo(name, speed) {
    const now = await readCounters('teach');
    if (now === null) {
      setPoseState('could not read the counters');
      return;
    }
    try {
      const data = await request('GET', `/poses/${encodeURIComponent(name)}/move?from=${now.join(',')}&speed=${speed}`);
      if (data.command === null) {
        setPoseState(`already at ${name}`);
        return;
      }
      panel.send(data.command, 'pose');
      setPoseState(`going to ${name}${speed === 'full' ? ' at full speed' : ''}`);
    } catch (error) {
      setPoseState(error.message);
    }
  }

  // -- start -----------------------------------------------------------------

  document.addEventListener('DOMContentLoaded', () => {
    buildCard();
    $('record').addEventListener('click', toggleRecord);
    $('record-download').addEventListener('click', download);
    $('record-clear').addEventListener('click', () => {
      recorded = [];
      showRecording();
    });
    $('play-file').addEventListener('change', loadFile);
    $('play').addEventListener('click', startPlay);
    $('play-stop').addEventListener('click', () => stopPlay('stopped; every motor stopped', true));
    $('pose-form').addEventListener('submit', savePose);
    panel.onSend(onSend);
    panel.onStatus(onStatus);
    panel.onStopAll(() => stopPlay('stopped by STOP ALL', false));
    setInterval(() => {
      if (recording) showRecording();
    }, 500);
    showRecording();
    loadPoses();
  });

  window.halfstepTeach = { script: () => scriptText(), playing: () => play !== null, recording: () => recording !== null };
})();
