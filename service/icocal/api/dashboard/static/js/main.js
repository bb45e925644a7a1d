// The page: who you are (token), where you are (#/..., #/session/ID, #/history/SERIAL).

import { html, render, useState, useEffect } from "./html.js";
import { request, storedToken, storeToken, ApiError } from "./api.js";
import { BenchView } from "./bench.js";
import { SessionView } from "./session.js";
import { HistoryView } from "./history.js";

function route() {
  const parts = window.location.hash.replace(/^#\/?/, "").split("/").map(decodeURIComponent);
  if (parts[0] === "session" && parts[1]) return { view: "session", id: parts[1] };
  if (parts[0] === "history") return { view: "history", serial: parts[1] || "" };
  return { view: "bench" };
}

// What this token may do: with auth on, the daemon says (GET /v1/auth/whoami).
async function capabilities(authEnabled) {
  if (!authEnabled) return { operator: true, reader: true };
  const who = await request("/v1/auth/whoami");
  return { operator: who.may_operate, reader: who.may_read };
}

function TokenForm({ message, onToken }) {
  const [value, setValue] = useState("");
  return html`<form class="token" onSubmit=${(e) => { e.preventDefault(); onToken(value.trim()); }}>
    <h2>Sign in</h2>
    <p>This daemon asks for an API token (made with <code>icocal token new</code>). It is kept in this browser.</p>
    ${message && html`<p class="problem" role="alert" data-testid="auth-problem">${message}</p>`}
    <label>Token <input type="password" name="token" autocomplete="off" value=${value}
      onInput=${(e) => setValue(e.target.value)} /></label>
    <button type="submit">Use this token</button>
  </form>`;
}

function App() {
  const [where, setWhere] = useState(route());
  const [info, setInfo] = useState(null);
  const [caps, setCaps] = useState(null);
  const [authMessage, setAuthMessage] = useState("");
  const [problem, setProblem] = useState("");
  const [attempt, setAttempt] = useState(0);

  useEffect(() => {
    const onHash = () => setWhere(route());
    window.addEventListener("hashchange", onHash);
    return () => window.removeEventListener("hashchange", onHash);
  }, []);

  useEffect(() => {
    (async () => {
      try {
        const about = info || (await request("/v1/info"));
        setInfo(about);
        if (about.auth_enabled && !storedToken()) {
          setCaps(null);
          return;
        }
        setCaps(await capabilities(about.auth_enabled));
        setProblem("");
      } catch (err) {
        if (err instanceof ApiError && err.status === 401) {
          storeToken("");
          setAuthMessage(err.message);
          setCaps(null);
        } else setProblem(err.message);
      }
    })();
  }, [attempt]);

  // A 401 anywhere means the stored token no longer works: ask again, saying why.
  function onError(err) {
    if (err instanceof ApiError && err.status === 401) {
      storeToken("");
      setAuthMessage(err.message);
      setCaps(null);
    }
  }
  function useToken(token) {
    storeToken(token);
    setAuthMessage(token ? "" : "Enter a token.");
    setAttempt(attempt + 1);
  }

  const signedIn = info && caps;
  return html`<header class="top">
      <h1><a href="#/">icocal</a> <span class="small">${info ? info.bench_id : ""}${info && info.simulation.enabled ? " (simulated bench)" : ""}</span></h1>
      <nav aria-label="views"><a href="#/" aria-current=${where.view === "bench" ? "page" : null}>Bench</a>
        <a href="#/history" aria-current=${where.view === "history" ? "page" : null}>Unit history</a>
        ${info && info.auth_enabled && storedToken() && html`<button type="button" class="link" onClick=${() => { storeToken(""); setCaps(null); setAuthMessage(""); }}>Forget token</button>`}
      </nav>
    </header>
    <main>
      ${problem && html`<p class="problem" role="alert">${problem}</p>`}
      ${info && !caps && !problem && info.auth_enabled && !storedToken() && html`<${TokenForm} message=${authMessage} onToken=${useToken} />`}
      ${signedIn && caps.operator !== undefined && info.auth_enabled && !caps.operator && !caps.reader &&
        html`<p class="problem" role="alert">This token may neither read the bench nor run sessions.</p>`}
      ${signedIn && where.view === "bench" && html`<${BenchView} caps=${caps} onError=${onError} />`}
      ${signedIn && where.view === "session" && html`<${SessionView} key=${where.id} id=${where.id} caps=${caps} onError=${onError} />`}
      ${signedIn && where.view === "history" && html`<${HistoryView} serial=${where.serial} />`}
    </main>`;
}

render(html`<${App} />`, document.getElementById("app"));
