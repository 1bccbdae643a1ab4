/**
 * The dead-man enable signal's sender, in a worker of its own (see EnableSignal in api.ts).
 *
 * The page's main thread draws the endoscope frames, the B-scans and the plots; on a loaded
 * machine one of its tasks can take longer than the service's enable timeout (0.5 s), and a timer
 * on that thread then fires late: the scan paused with the console open and working. Here the
 * timer runs beside the drawing. The page still proves it is alive: it posts "alive" every
 * ALIVE_PERIOD_MS, and this worker sends nothing once the last one is older than `stall_ms`, so a
 * frozen page pauses the scan within `stall_ms` plus the service's timeout.
 *
 * From the page: {type: "start", url, period_ms, stall_ms}, {type: "alive"}, {type: "stall"}
 * (the page is hidden: nothing more is sent until the next "alive"), {type: "stop"}.
 * To the page: {type: "held", held} with each answer of the service ("1": this console holds
 * the lease).
 */

type FromPage =
  | { type: "start"; url: string; period_ms: number; stall_ms: number }
  | { type: "alive" }
  | { type: "stall" }
  | { type: "stop" };

interface WorkerScope {
  onmessage: ((event: MessageEvent<FromPage>) => void) | null;
  postMessage(message: { type: "held"; held: boolean }): void;
}

const scope = self as unknown as WorkerScope;
let socket: WebSocket | null = null;
let timer = 0;
let on = false;
let url = "";
let stallMs = 2000;
let aliveAt = 0;

function connect(): void {
  if (!on) return;
  const ws = new WebSocket(url);
  ws.onmessage = (e: MessageEvent) => scope.postMessage({ type: "held", held: e.data === "1" });
  ws.onclose = () => {
    if (socket === ws) socket = null;
    if (on) setTimeout(connect, 500);
  };
  ws.onerror = () => ws.close();
  socket = ws;
}

function tick(): void {
  if (socket?.readyState !== WebSocket.OPEN) return;
  if (performance.now() - aliveAt > stallMs) return; // the page froze: let the scan pause
  socket.send("1");
}

scope.onmessage = (event: MessageEvent<FromPage>) => {
  const m = event.data;
  if (m.type === "alive") {
    aliveAt = performance.now();
  } else if (m.type === "stall") {
    aliveAt = -Infinity;
  } else if (m.type === "start") {
    if (on) return;
    on = true;
    url = m.url;
    stallMs = m.stall_ms;
    aliveAt = performance.now();
    connect();
    timer = setInterval(tick, m.period_ms);
  } else {
    on = false;
    clearInterval(timer);
    socket?.close();
    socket = null;
    scope.postMessage({ type: "held", held: false });
  }
};
