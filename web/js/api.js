/** The bench's REST API under /api, as this page's client (its X-Client-Id holds the control lease). */

/** A request the server refused (status 4xx) or could not answer (status 0); the message is the server's. */
export class ApiError extends Error {
  constructor(status, message) {
    super(message);
    this.status = status;
  }
}

function newClientId() {
  const bytes = crypto.getRandomValues(new Uint8Array(4));
  return "cockpit-" + Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

/** One id per browser tab (kept across reloads of the tab, so a reload keeps the lease). */
export const clientId = sessionStorage.getItem("hilbench.client_id") || newClientId();
sessionStorage.setItem("hilbench.client_id", clientId);

/** Call `method path` with an optional JSON body; resolves to the JSON answer, rejects with ApiError. */
export async function api(method, path, body) {
  const headers = { "X-Client-Id": clientId };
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
  if (!response.ok) throw new ApiError(response.status, data?.detail ?? (text || response.statusText));
  return data;
}
