// The halfstep web panel (docs/web.md). Plain JavaScript, no framework, and
// no request to anything but the server that served this page.
//
// How this works. One WebSocket to /ws carries the line protocol: each
// command is one message, each reply one message, in order, so the panel
// keeps a FIFO of the commands waiting for their reply. Messages that start
// with "{" are status objects and redraw the panel. The socket reconnects by
// itself; while it is down every control but STOP ALL is disabled.
//
// Safety rules for jogging: a jog starts on press and stops on release, and
// also when the pointer leaves the button, the press is cancelled, the button
// or the window loses focus, or the page is hidden, so no lost release can
// leave a motor running. Jogs use M!D! (merge, keep the wait mode): they
// replace only that motor's instruction and leave the others running.
(() => {
  'use strict';

  const MOTORS = [0, 1, 2, 3, 4, 5];
  const DEFAULT_NAMES = ['base', 'shoulder', 'elbow', 'wrist', 'hand', 'plier'];
  const STOP_ALL = 'C!W!A,N,H,0,1'; // every motor still, the chain empty
  const LOG_LIMIT = 300; // console entries kept on the page
  const HISTORY_LIMIT = 100; // console commands remembered
  const HISTORY_KEY = 'halfstep.history';
  const RETRY_MIN_MS = 500;
  const RETRY_MAX_MS = 5000;

  const $ = (id) => document.getElementById(id);
  const el = (tag, className, text) => {
    const node = document.createElement(tag);
    if (className) node.className = className;
    if (text !== undefined) node.textContent = text;
    return node;
  };

  // -- the connection ------------------------------------------------------

  let socket = null;
  let pending = []; // log entries waiting for their reply, oldest first
  let retries = 0;
  let retryTimer = null;

  function connected() {
    return socket !== null && socket.readyState === WebSocket.OPEN;
  }

  function setConnection(state, text) {
    const conn = $('conn');
    conn.dataset.state = state;
    conn.textContent = text;
    document.body.classList.toggle('offline', state !== 'connected');
    for (const control of document.querySelectorAll('.control, .nudge input, .nudge select')) {
      control.disabled = state !== 'connected';
    }
    for (const listener of listeners.connection) listener(state);
  }

  function connect() {
    retryTimer = null;
    setConnection('connecting', retries ? `disconnected: reconnecting (try ${retries + 1})…` : 'connecting…');
    const scheme = location.protocol === 'https:' ? 'wss://' : 'ws://';
    // deadman=1: the server stops this page's jogs if the socket is lost.
    const ws = new WebSocket(scheme + location.host + '/ws?deadman=1');
    socket = ws;
    ws.onopen = () => {
      retries = 0;
      setConnection('connected', 'connected');
    };
    ws.onmessage = (event) => receive(event.data);
    ws.onclose = () => {
      if (socket !== ws) return;
      socket = null;
      jogging.clear();
      for (const entry of pending) {
        finish(entry, 'no reply: the connection was lost', 'lost');
        if (entry.onReply) entry.onReply(null);
      }
      pending = [];
      forgetState();
      const delay = Math.min(RETRY_MIN_MS * 2 ** retries, RETRY_MAX_MS);
      retries += 1;
      setConnection('disconnected', `disconnected: reconnecting in ${(delay / 1000).toFixed(1)} s`);
      retryTimer = setTimeout(connect, delay);
    };
  }

  function receive(data) {
    if (typeof data === 'string' && data.startsWith('{')) {
      let message;
      try {
        message = JSON.parse(data);
      } catch (error) {
        return;
      }
      if (message.type === 'status') showStatus(message);
      return;
    }
    const entry = pending.shift();
    if (entry) finish(entry, data, data.startsWith('ERR') ? 'err' : 'ok');
    if (entry && entry.onReply) entry.onReply(data);
  }

  // Listeners of other scripts (teach.js), through window.halfstepPanel.
  const listeners = { send: [], status: [], stopAll: [], connection: [] };

  // Sends one command; every command gets a console entry with its reply.
  // onReply, if given, gets the reply text, or null if none will come.
  function send(command, source, onReply) {
    const entry = addEntry(command, source);
    if (!connected()) {
      finish(entry, 'not sent: not connected', 'lost');
      if (onReply) onReply(null);
      return false;
    }
    // A command a listener sends from here goes out before this one.
    for (const listener of listeners.send) listener(command, source);
    socket.send(command);
    entry.onReply = onReply || null;
    pending.push(entry);
    return true;
  }


  // -- the console ---------------------------------------------------------

  function addEntry(command, source) {
    const log = $('log');
    const entry = el('li', `entry from-${source}`);
    // The source in a column of its own; the command and its reply share the
    // rest, the reply after the command or on lines of its own below it.
    const said = el('span', 'said');
    said.append(el('code', 'cmd', command), el('span', 'reply', '…'));
    entry.append(el('span', 'source', source), said);
    const stick = log.scrollTop + log.clientHeight >= log.scrollHeight - 4;
    log.append(entry);
    while (log.children.length > LOG_LIMIT) log.firstElementChild.remove();
    if (stick) log.scrollTop = log.scrollHeight;
    return entry;
  }

  function finish(entry, text, kind) {
    const reply = entry.querySelector('.reply');
    reply.textContent = text;
    entry.classList.add(kind);
  }

  let history = [];
  try {
    history = JSON.parse(localStorage.getItem(HISTORY_KEY) || '[]').slice(-HISTORY_LIMIT);
  } catch (error) {
    history = [];
  }
  let historyAt = history.length;

  function remember(command) {
    if (history[history.length - 1] !== command) history.push(command);
    history = history.slice(-HISTORY_LIMIT);
    historyAt = history.length;
    try {
      localStorage.setItem(HISTORY_KEY, JSON.stringify(history));
    } catch (error) {
      // private mode or full: the history lives for this page only
    }
  }

  function setupConsole() {
    const input = $('command');
    $('console-form').addEventListener('submit', (event) => {
      event.preventDefault();
      const command = input.value.trim();
      if (!command) return;
      remember(command);
      send(command, 'console');
      input.value = '';
    });
    input.addEventListener('keydown', (event) => {
      if (event.key === 'ArrowUp' && historyAt > 0) {
        historyAt -= 1;
      } else if (event.key === 'ArrowDown' && historyAt < history.length) {
        historyAt += 1;
      } else {
        return;
      }
      event.preventDefault();
      input.value = history[historyAt] || '';
    });
    $('show-panel').addEventListener('change', (event) => {
      $('log').classList.toggle('console-only', !event.target.checked);
    });
  }

  // -- motion controls -----------------------------------------------------

  const jogging = new Map(); // motor -> 'L' | 'R'

  function period() {
    return $('period').value.trim() || '1';
  }

  function jogStart(motor, dir) {
    if (jogging.get(motor) === dir) return;
    jogging.set(motor, dir);
    send(`M!D!${motor},${dir},U,0,${period()}`, 'jog');
  }

  function jogStop(motor) {
    if (!jogging.has(motor)) return;
    jogging.delete(motor);
    send(`M!D!${motor},N,U,0,1`, 'jog');
  }

  function jogStopAll() {
    for (const motor of [...jogging.keys()]) jogStop(motor);
  }

  function stopAll() {
    jogging.clear();
    for (const listener of listeners.stopAll) listener();
    send(STOP_ALL, 'stop');
  }

  function setupJog(button, motor) {
    const dir = button.dataset.dir;
    button.addEventListener('pointerdown', (event) => {
      if (event.button !== 0 || button.disabled) return;
      event.preventDefault();
      button.focus();
      jogStart(motor, dir);
    });
    for (const type of ['pointerup', 'pointerleave', 'pointercancel', 'blur']) {
      button.addEventListener(type, () => jogStop(motor));
    }
    button.addEventListener('keydown', (event) => {
      if ((event.key === ' ' || event.key === 'Enter') && !event.repeat) jogStart(motor, dir);
      if (event.key === ' ' || event.key === 'Enter') event.preventDefault();
    });
    button.addEventListener('keyup', (event) => {
      if (event.key === ' ' || event.key === 'Enter') jogStop(motor);
    });
    button.addEventListener('contextmenu', (event) => event.preventDefault());
  }

  function buildRows() {
    const template = $('motor-row');
    const rows = $('motor-rows');
    for (const motor of MOTORS) {
      const row = template.content.firstElementChild.cloneNode(true);
      const name = DEFAULT_NAMES[motor];
      row.dataset.motor = String(motor);
      row.querySelector('.motor-num').textContent = String(motor);
      row.querySelector('.motor-name').textContent = name;
      const home = row.querySelector('.home-btn');
      home.setAttribute('aria-label', `home motor ${motor} on its switch`);
      home.title = `Home motor ${motor} on its switch (HOME ${motor}); STOP ALL cancels it`;
      home.addEventListener('click', () => homeOnSwitches(`HOME ${motor}`));
      for (const button of row.querySelectorAll('.jog-btn')) {
        setupJog(button, motor);
        button.setAttribute('aria-label', `jog motor ${motor} ${button.dataset.dir === 'L' ? 'left' : 'right'}, press and hold`);
      }
      const value = row.querySelector('.nudge-value');
      const unit = row.querySelector('.nudge-unit');
      value.setAttribute('aria-label', `nudge amount for motor ${motor}`);
      unit.setAttribute('aria-label', `nudge unit for motor ${motor}`);
      for (const button of row.querySelectorAll('.nudge-btn')) {
        const dir = button.dataset.dir;
        button.setAttribute('aria-label', `nudge motor ${motor} ${dir === 'L' ? 'left' : 'right'}`);
        button.addEventListener('click', () => {
          const amount = value.value.trim() || '0';
          send(`M!D!${motor},${dir},${unit.value},${amount},${period()}`, 'nudge');
        });
      }
      rows.append(row);
    }
  }

  function setupButtons() {
    const dialog = $('reinit-dialog');
    // STOP ALL also cancels a Re-init waiting for its confirmation.
    const stopEverything = () => {
      if (dialog.open) dialog.close('cancel');
      stopAll();
    };
    $('stop-all').addEventListener('click', stopEverything);
    // Escape stops everything from anywhere, inputs and the dialog included.
    document.addEventListener(
      'keydown',
      (event) => {
        if (event.key === 'Escape') stopEverything();
      },
      true,
    );
    window.addEventListener('blur', jogStopAll);
    document.addEventListener('visibilitychange', () => {
      if (document.hidden) jogStopAll();
    });
    // A release anywhere ends every jog, even one whose button lost the event.
    document.addEventListener('pointerup', jogStopAll);
    $('reset-counters').addEventListener('click', () => send('C!!', 'button'));
    $('home-all').addEventListener('click', () => homeOnSwitches('HOME'));
    // The confirmation is not a modal dialog: showModal() would make the whole
    // page inert, STOP ALL included. It is shown over the page instead, and
    // only the cards (main) are made inert and dimmed; the bar, and so STOP
    // ALL, stays above it and live.
    $('reinit').addEventListener('click', () => {
      $('main').inert = true;
      document.body.classList.add('dialog-open');
      dialog.show();
    });
    dialog.addEventListener('close', () => {
      $('main').inert = false;
      document.body.classList.remove('dialog-open');
      if (dialog.returnValue === 'confirm') send('R!!', 'button');
      dialog.returnValue = '';
    });
  }

  // -- homing on switches ----------------------------------------------------

  // HOME's reply comes once the homing is over, and the server answers a
  // connection's lines in order: sent on the panel's socket, it would hold
  // every command after it, STOP ALL included. So it goes on a socket of its
  // own, closed once answered; STOP ALL, on the panel's, cancels it.
  function homeOnSwitches(line) {
    const entry = addEntry(line, 'button');
    if (!connected()) {
      finish(entry, 'not sent: not connected', 'lost');
      return;
    }
    for (const listener of listeners.send) listener(line, 'button');
    const scheme = location.protocol === 'https:' ? 'wss://' : 'ws://';
    const ws = new WebSocket(scheme + location.host + '/ws');
    let answered = false;
    ws.onopen = () => ws.send(line);
    ws.onmessage = (event) => {
      if (typeof event.data !== 'string' || event.data.startsWith('{')) return;
      answered = true;
      finish(entry, event.data, event.data.startsWith('ERR') ? 'err' : 'ok');
      ws.close();
    };
    ws.onclose = () => {
      if (!answered) finish(entry, 'no reply: the connection was lost', 'lost');
    };
  }

  // A jog or nudge toward a limit the motor stands on would be stopped at
  // once: its button is greyed out (the server refuses or stops it anyway).
  function showLimits(row, m) {
    const low = m.min === null || m.min === undefined ? '' : String(m.min);
    const high = m.max === null || m.max === undefined ? '' : String(m.max);
    const limits = row.querySelector('.limits');
    limits.textContent = low === '' && high === '' ? '–' : `${low || '−∞'} … ${high || '∞'}`;
    limits.classList.toggle('holding', Boolean(m.limits_hold));
    limits.title = m.limits_hold ? 'the soft limits hold' : 'the soft limits hold once the motor is homed';
    const atMin = Boolean(m.limits_hold) && m.min !== null && m.position <= m.min;
    const atMax = Boolean(m.limits_hold) && m.max !== null && m.position >= m.max;
    for (const button of row.querySelectorAll('.jog-btn, .nudge-btn')) {
      const blocked = button.dataset.dir === 'L' ? atMin : atMax;
      button.classList.toggle('at-limit', blocked);
      if (connected()) button.disabled = blocked;
      if (blocked) button.title = `motor ${m.motor} is at its soft ${button.dataset.dir === 'L' ? 'min' : 'max'}`;
      else if (button.classList.contains('jog-btn')) button.title = 'press and hold';
      else button.removeAttribute('title');
    }
  }

  // -- status --------------------------------------------------------------

  function showStatus(status) {
    for (const m of status.motors) {
      const row = document.querySelector(`#motor-rows tr[data-motor="${m.motor}"]`);
      if (!row) continue;
      row.querySelector('.motor-name').textContent = m.name;
      row.querySelector('.counter').textContent = String(m.counter);
      row.querySelector('.degrees').textContent = m.degrees === null ? '–' : `${m.degrees.toFixed(1)}°`;
      // Where the motor is (STATUS's position; C!! leaves it, HOME HERE sets it).
      if (m.position !== undefined) {
        const degrees = m.position_degrees === null ? '' : ` (${m.position_degrees.toFixed(1)}°)`;
        row.querySelector('.position').textContent = `${m.position}${degrees}`;
        row.querySelector('.homed').hidden = !m.homed;
      }
      if (m.min !== undefined) showLimits(row, m);
      const home = row.querySelector('.home-btn');
      home.hidden = !m.switch;
      if (connected()) home.disabled = Boolean(status.homing);
      row.classList.toggle('running', m.running);
      const degrees = row.querySelector('.nudge-unit option[value="D"]');
      degrees.disabled = m.halfsteps_per_degree === null;
      if (degrees.disabled && row.querySelector('.nudge-unit').value === 'D') {
        row.querySelector('.nudge-unit').value = 'H';
      }
    }
    const homeAll = $('home-all');
    homeAll.hidden = !status.motors.some((m) => m.switch);
    if (connected()) homeAll.disabled = Boolean(status.homing);
    document.body.classList.toggle('homing', Boolean(status.homing));
    showFault(status.fault);
    showChain(status);
    drawArm(status.motors);
    for (const listener of listeners.status) listener(status);
  }

  // Disconnected, the panel no longer knows what runs: no green dot, no
  // "running" badge, until the next status says so again. The counters stay,
  // as last known.
  function forgetState() {
    for (const row of document.querySelectorAll('#motor-rows tr.running')) row.classList.remove('running');
    const current = $('current');
    current.replaceChildren(el('p', 'muted', 'not connected: the chain is not known'));
    $('queue-length').textContent = '?';
    $('queued').replaceChildren();
  }

  function showFault(fault) {
    const banner = $('fault');
    banner.hidden = fault === null;
    banner.textContent = fault === null ? '' : `robot fault: ${fault}. Re-init (R!!) to recover.`;
  }

  const WAIT_MODES = { W: 'W: over when all have ended', N: 'N: over when one has ended' };

  function showChain(status) {
    const current = $('current');
    current.replaceChildren();
    if (status.current === null) {
      current.append(el('p', 'muted', 'idle: the chain is empty'));
    } else {
      const set = status.current;
      const head = el('p', 'set-head');
      head.append(el('strong', '', `current set #${set.index}`), ` · wait mode ${WAIT_MODES[set.wait_mode] || set.wait_mode}`);
      const list = el('ul', 'instructions');
      for (const i of set.instructions) {
        const item = el('li', i.state);
        item.append(el('span', 'motor-tag', `${i.motor} ${nameOf(status, i.motor)}`), el('code', '', i.text), el('span', 'state', i.state));
        list.append(item);
      }
      current.append(head, list);
    }
    $('queue-length').textContent = String(status.queue_length);
    const queued = $('queued');
    queued.replaceChildren();
    for (const q of status.queued) {
      const item = el('li');
      item.append(el('span', 'set-index', `#${q.index}`), el('span', 'mode', q.wait_mode), el('code', '', q.text));
      queued.append(item);
    }
    const more = status.queue_length - status.queued.length;
    if (more > 0) queued.append(el('li', 'muted', `… and ${more} more`));
  }

  function nameOf(status, motor) {
    const m = status.motors.find((x) => x.motor === motor);
    return m ? m.name : DEFAULT_NAMES[motor];
  }

  // -- the drawing ---------------------------------------------------------

  const SVG = 'http://www.w3.org/2000/svg';
  // The drawing's geometry (index.html: viewBox 0 0 504 396, ground line at
  // y = 392). Whatever the angles, nothing drawn is farther from the shoulder
  // than REACH: the links, the hand's circle (9), the jaws (JAW), the plier's
  // label beyond them (10) and half a glyph or a stroke (7). The shoulder is
  // REACH + 4 from the top and the right edge and from the ground line, and
  // clear of the dial on its left, so no pose leaves the drawing.
  const LINKS = [64, 52, 30]; // shoulder-elbow, elbow-wrist, wrist-hand, in drawing units
  const JAW = 20;
  const REACH = LINKS[0] + LINKS[1] + LINKS[2] + 9 + JAW + 10 + 7; // 192
  const SHOULDER = [308, 196];

  function svg(tag, attributes, text) {
    const node = document.createElementNS(SVG, tag);
    for (const [key, value] of Object.entries(attributes)) node.setAttribute(key, value);
    if (text !== undefined) node.textContent = text;
    return node;
  }

  function angleOf(m) {
    return m.degrees !== null ? m.degrees : 0;
  }

  // Joints 1 to 3 are numbered circles; the hand (4) is a dial whose tick
  // shows its rotation; the plier (5) is two jaws past it.
  function buildJoints(joints) {
    for (let k = 0; k < 3; k += 1) {
      const g = svg('g', {});
      g.append(svg('circle', { r: '9', class: 'joint' }), svg('text', { class: 'joint-num', y: '4', 'text-anchor': 'middle' }, String(k + 1)));
      joints.append(g);
    }
    const hand = svg('g', {});
    hand.append(
      svg('circle', { r: '9', class: 'joint hand' }),
      svg('line', { class: 'tick', x1: '0', y1: '0', x2: '0', y2: '-8' }),
      svg('text', { class: 'label', x: '12', y: '16' }, '4'),
    );
    joints.append(hand);
    joints.append(svg('text', { class: 'label', id: 'plier-label' }, '5'));
  }

  function drawArm(motors) {
    const deg = motors.map(angleOf);
    $('dial-needle').setAttribute('transform', `rotate(${deg[0]})`);
    let [x, y] = SHOULDER;
    let heading = 0; // degrees from straight up, clockwise
    const points = [[x, y]];
    for (let k = 0; k < 3; k += 1) {
      heading += deg[k + 1];
      const rad = (heading * Math.PI) / 180;
      x += LINKS[k] * Math.sin(rad);
      y -= LINKS[k] * Math.cos(rad);
      points.push([x, y]);
    }
    $('links').setAttribute('points', points.map((p) => p.map((v) => v.toFixed(1)).join(',')).join(' '));
    const joints = $('joints');
    if (!joints.children.length) buildJoints(joints);
    for (let k = 0; k < 4; k += 1) {
      joints.children[k].setAttribute('transform', `translate(${points[k][0].toFixed(1)} ${points[k][1].toFixed(1)})`);
    }
    joints.children[3].querySelector('.tick').setAttribute('transform', `rotate(${deg[4]})`);
    // The jaws open with the plier's steps (it has no degree scale).
    const open = Math.max(6, Math.min(40, 14 + motors[5].counter / 20));
    const [hx, hy] = points[3];
    const base = (heading * Math.PI) / 180;
    const bx = hx + 9 * Math.sin(base);
    const by = hy - 9 * Math.cos(base);
    for (const [id, sign] of [['jaw-a', -1], ['jaw-b', 1]]) {
      const rad = ((heading + sign * open) * Math.PI) / 180;
      const jaw = $(id);
      jaw.setAttribute('x1', bx.toFixed(1));
      jaw.setAttribute('y1', by.toFixed(1));
      jaw.setAttribute('x2', (bx + JAW * Math.sin(rad)).toFixed(1));
      jaw.setAttribute('y2', (by - JAW * Math.cos(rad)).toFixed(1));
    }
    const label = $('plier-label');
    label.setAttribute('x', (bx + (JAW + 10) * Math.sin(base) - 3).toFixed(1));
    label.setAttribute('y', (by - (JAW + 10) * Math.cos(base) + 4).toFixed(1));
  }

  // -- start ---------------------------------------------------------------

  document.addEventListener('DOMContentLoaded', () => {
    buildRows();
    setupButtons();
    setupConsole();
    drawArm(MOTORS.map((motor) => ({ motor, counter: 0, degrees: motor === 5 ? null : 0 })));
    setConnection('connecting', 'connecting…');
    connect();
  });

  // For the browser tests and the curious: what the panel is waiting for.
  // The hooks of teach.js and session.js: send, and listen to what is sent,
  // each status, STOP ALL, the connection's state.
  window.halfstepPanel = {
    pending: () => pending.length,
    jogging: () => [...jogging.keys()],
    home: homeOnSwitches, // home('HOME 1'): on a socket of its own (see homeOnSwitches)
    retryTimer: () => retryTimer,
    drawArm, // drawArm([{ motor, counter, degrees }, ...]): the sketch at any counters
    reach: REACH,
    connected,
    send,
    onSend: (listener) => listeners.send.push(listener),
    onStatus: (listener) => listeners.status.push(listener),
    onStopAll: (listener) => listeners.stopAll.push(listener),
    // onConnection(listener): listener(state) on each change, state being
    // 'connecting', 'connected' or 'disconnected' (session.js).
    onConnection: (listener) => listeners.connection.push(listener),
  };
})();
