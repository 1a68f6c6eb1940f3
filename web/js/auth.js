// Who is looking: GET /api/whoami gives the role (none, viewer, operator); the login box
// posts the token to /api/login (the server answers with an HttpOnly cookie, so the token is
// never kept by the page); the printed URL /login?token=... does the same and lands here.
// whoami also gives the user's name: the test form's operator (onName).

import { api } from "./api.js";

const $ = (id) => document.getElementById(id);

export class Auth {
  constructor(onRole) {
    this.onRole = onRole;
    this.role = "none";
    this.name = null; // the logged-in user's name (null: not logged in)
    this.enabled = true;
    this.onName = null; // onName(name | null) after every refresh
    this.form = $("login-form");
    this.token = $("login-token");
    this.error = $("login-error");
    this.logoutButton = $("logout-button");
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.login(this.token.value.trim());
    });
    this.logoutButton.addEventListener("click", () => this.logout());
  }

  async refresh() {
    const res = await api.whoami();
    if (res.ok && res.data) {
      this.enabled = res.data.auth !== false;
      this.name = res.data.name || null;
      this.set(res.data.role || "none");
    } else {
      this.error.textContent = res.message;
      this.name = null;
      this.set("none");
    }
    if (this.onName) this.onName(this.enabled ? this.name : null);
    return this.role;
  }

  async login(token) {
    this.error.textContent = "";
    if (!token) {
      this.error.textContent = "enter the token";
      return;
    }
    const res = await api.login(token);
    this.token.value = "";
    if (!res.ok) {
      this.error.textContent = res.status === 401 ? "unknown token" : res.message;
      return;
    }
    await this.refresh();
  }

  async logout() {
    await api.logout();
    await this.refresh();
  }

  set(role) {
    const changed = role !== this.role;
    this.role = role;
    document.body.dataset.role = role;
    const badge = $("role-badge");
    badge.dataset.role = role;
    const named = this.name && this.name !== role; // a shared token's name is its role
    badge.textContent = !this.enabled ? "no access control" : role === "none" ? "not logged in" : named ? `${this.name} · ${role}` : role;
    badge.title = this.name && role !== "none" ? `logged in as ${this.name}` : "";
    this.form.hidden = role === "operator" || !this.enabled;
    this.logoutButton.hidden = role === "none" || !this.enabled;
    $("viewer-note").hidden = role !== "viewer";
    if (changed && this.onRole) this.onRole(role);
  }
}
