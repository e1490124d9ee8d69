// Checks before launch: while the person edits a form, the spec it would send is checked by
// the backend (POST /api/runs/check, the same checks as POST /api/runs), its 422 is shown
// next to each field, and the submit button stays disabled while the spec is invalid or
// while the check is under way. Errors the form finds itself (a field that is not JSON)
// disable it the same way.

import { asApiError, post } from "./api";
import { claimFieldErrors, debounce, showError } from "./dom";

const CHECK_DELAY_MS = 250;

export interface LiveCheck {
  /** Check again (debounced): call on every change of the form. */
  changed(): void;
  /** Resolves once the latest check has answered. */
  settled(): Promise<void>;
}

/**
 * ``spec()`` builds the body or throws an Error whose message starts with a field name
 * ("controller parameters: …"); ``problem`` shows what no field claims.
 */
export function liveCheck(form: HTMLElement, button: HTMLButtonElement, problem: HTMLElement,
  spec: () => Record<string, unknown>): LiveCheck {
  let generation = 0;
  let pending: Promise<void> = Promise.resolve();
  let lastChecked: string | null = null; // the spec the latest check was of (JSON)
  const setState = (state: "checking" | "valid" | "invalid") => {
    form.dataset.check = state;
    button.disabled = state !== "valid";
  };

  const run = async () => {
    const mine = ++generation;
    setState("checking");
    let body: Record<string, unknown>;
    try {
      body = spec();
    } catch (error) {
      lastChecked = null;
      claimFieldErrors(form, []);
      showError(problem, error);
      setState("invalid");
      return;
    }
    lastChecked = JSON.stringify(body);
    try {
      await post("/api/runs/check", body);
      if (mine !== generation) return;
      claimFieldErrors(form, []);
      showError(problem, null);
      setState("valid");
    } catch (error) {
      if (mine !== generation) return;
      const e = asApiError(error);
      if (e.status === 422) {
        showError(problem, e, claimFieldErrors(form, e.fields));
        setState("invalid");
      } else {
        // The check could not be made (a service is away): the backend decides at submission.
        claimFieldErrors(form, []);
        showError(problem, null);
        setState("valid");
      }
    }
  };
  const debounced = debounce(() => { pending = run(); }, CHECK_DELAY_MS);
  const unchanged = () => {
    try {
      return lastChecked !== null && JSON.stringify(spec()) === lastChecked;
    } catch {
      return false;
    }
  };
  return {
    // A change event that leaves the spec as it was (a field losing focus, as when the person
    // presses the button) must not switch the button off under the click.
    changed: () => {
      if (unchanged()) return;
      setState("checking");
      debounced();
    },
    settled: () => pending,
  };
}
