// Talking to the daemon: the bearer token, JSON requests, problem documents as sentences.

const TOKEN_KEY = "icocal.token";

export function storedToken() {
  return window.localStorage.getItem(TOKEN_KEY) || "";
}

export function storeToken(token) {
  if (token) window.localStorage.setItem(TOKEN_KEY, token);
  else window.localStorage.removeItem(TOKEN_KEY);
}

export function authHeaders() {
  const token = storedToken();
  return token ? { Authorization: `Bearer ${token}` } : {};
}

// An HTTP answer that was not 2xx, with what the daemon's problem document said.
export class ApiError extends Error {
  constructor(status, problem) {
    super(problemSentence(status, problem));
    this.status = status;
    this.problem = problem;
  }
}

// What a person should read for a problem document (RFC 9457, docs/api.md).
export function problemSentence(status, problem) {
  const detail = problem && problem.detail ? problem.detail : "";
  if (status === 401) {
    return problem && problem.detail && /not valid/.test(problem.detail)
      ? "The daemon did not accept this token. Check it and enter it again."
      : "The daemon needs a token. Enter one made with `icocal token new`.";
  }
  if (status === 403) {
    const scope = problem && problem.required_scope;
    return scope
      ? `This token may not do that: it needs the ${scope} scope. ${detail}`.trim()
      : `This token may not do that. ${detail}`.trim();
  }
  if (problem && Array.isArray(problem.errors) && problem.errors.length) {
    const parts = problem.errors.map((e) => `${e.loc.filter((p) => p !== "body").join(".")}: ${e.msg}`);
    return `The daemon refused the request: ${parts.join("; ")}.`;
  }
  if (problem && (problem.detail || problem.title)) {
    return `${problem.title || "Error"}: ${detail || problem.title}`;
  }
  return `The daemon answered HTTP ${status}.`;
}

export async function request(path, { method = "GET", body, signal } = {}) {
  const headers = { Accept: "application/json", ...authHeaders() };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      signal,
    });
  } catch (err) {
    if (err.name === "AbortError") throw err;
    throw new Error("The daemon cannot be reached. Is it running, and is this network up?");
  }
  if (!response.ok) {
    let problem = null;
    try {
      problem = await response.json();
    } catch {
      problem = null;
    }
    throw new ApiError(response.status, problem);
  }
  if (response.status === 204) return null;
  return response.json();
}

// Downloads need the bearer header too, so a plain link will not do: fetch, then save.
export async function download(path, filename) {
  const response = await fetch(path, { headers: authHeaders() });
  if (!response.ok) {
    let problem = null;
    try {
      problem = await response.json();
    } catch {
      problem = null;
    }
    throw new ApiError(response.status, problem);
  }
  const url = URL.createObjectURL(await response.blob());
  const link = document.createElement("a");
  link.href = url;
  link.download = filename;
  document.body.appendChild(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}
