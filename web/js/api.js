/** The bench's REST API under /api, as this page's client: its id, issued by the server (a secret sent as
 * X-Client-Id), is what holds the control lease; others see the page by the id's public name. */

/** A request the server refused (status 4xx) or could not answer (status 0); the message is the server's. */
export class ApiError extends Error {
  constructor(status, message, reason = null) {
    super(message);
    this.status = status;
    this.reason = reason;
  }
}

const CLIENT_KEY = "hilbench.client";

/** This tab's client, `{client_id, name}` (kept across reloads of the tab, so a reload keeps the lease). */
let client = JSON.parse(sessionStorage.getItem(CLIENT_KEY) || "null");
let registering = null;

async function register() {
  let response;
  try {
    response = await fetch("/api/clients", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ label: "cockpit" }),
    });
  } catch {
    throw new ApiError(0, "the bench does not answer");
  }
  const data = await response.json().catch(() => null);
  if (!response.ok) throw new ApiError(response.status, data?.detail ?? response.statusText, data?.reason);
  client = data;
  sessionStorage.setItem(CLIENT_KEY, JSON.stringify(client));
  return client;
}

/** This page's client, asked of the server once (and again with `fresh` after the server forgot it). */
export function identify(fresh = false) {
  if (fresh) client = null;
  if (client) return Promise.resolve(client);
  registering ??= register().finally(() => { registering = null; });
  return registering;
}

/** The public name of this page's client (null until the server gave one). */
export const clientName = () => client?.name ?? null;

/** Call `method path` with an optional JSON body; resolves to the JSON answer, rejects with ApiError. */
export async function api(method, path, body, retried = false) {
  const me = await identify();
  const headers = { "X-Client-Id": me.client_id };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch("/api" + path, {
      method, headers, body: body === undefined ? undefined : JSON.stringify(body), cache: "no-store",
    });
  } catch {
    throw new ApiError(0, "the bench does not answer");
  }
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = null;
  }
  if (response.status === 403 && data?.reason === "unknown_client" && !retried) {
    await identify(true); // a restarted server forgot this page's id: a new one (the lease is not carried over)
    return api(method, path, body, true);
  }
  if (!response.ok) throw new ApiError(response.status, data?.detail ?? (text || response.statusText), data?.reason);
  return data;
}
