// One shared WebSocket to /api/events (every run's every state change), reconnected with
// back-off when it drops. Pages subscribe while they are shown.

import { wsUrl } from "./api";
import type { Run } from "./types";

type Listener = (run: Run) => void;
type StateListener = (connected: boolean) => void;

const listeners = new Set<Listener>();
const stateListeners = new Set<StateListener>();
let socket: WebSocket | null = null;
let retryMs = 500;
let connected = false;

function setConnected(value: boolean): void {
  connected = value;
  stateListeners.forEach((listener) => listener(value));
}

function connect(): void {
  socket = new WebSocket(wsUrl("/api/events"));
  socket.onopen = () => {
    retryMs = 500;
    setConnected(true);
  };
  socket.onmessage = (event) => {
    let message: { type?: string; run?: Run };
    try {
      message = JSON.parse(event.data);
    } catch {
      console.error("/api/events: not JSON", event.data);
      return;
    }
    if (message.type === "state" && message.run) {
      const run = message.run;
      listeners.forEach((listener) => listener(run));
    }
  };
  socket.onclose = () => {
    setConnected(false);
    socket = null;
    window.setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 10_000);
  };
}

/** Call ``listener`` with every run that changes; returns the unsubscribe function. */
export function onRunChange(listener: Listener): () => void {
  if (!socket) connect();
  listeners.add(listener);
  return () => listeners.delete(listener);
}

export function onEventsConnection(listener: StateListener): () => void {
  if (!socket) connect();
  stateListeners.add(listener);
  listener(connected);
  return () => stateListeners.delete(listener);
}
