// The path's own controls made here (not in index.html): "Draw again" beside Clear, and the
// confirm a partly reachable path asks (a <dialog> in the page: window.confirm would block it).

/** The "Draw again" button, after `after` in the toolbar; hidden until a path is on the tissue. */
export function drawAgainButton(after: HTMLElement, onClick: () => void): HTMLButtonElement {
  const b = document.createElement("button");
  b.id = "btn-draw-again";
  b.textContent = "Draw again";
  b.title = "replace the path on the tissue with a new drawing";
  b.hidden = true;
  b.addEventListener("click", onClick);
  after.after(b);
  return b;
}

let dialog: HTMLDialogElement | null = null;

/** Ask once: resolves true for "Scan the reachable part", false for Cancel (or Escape). */
export function askPartial(question: string): Promise<boolean> {
  if (!dialog) {
    dialog = document.createElement("dialog");
    dialog.id = "partial-confirm";
    dialog.innerHTML =
      '<p id="partial-question"></p><div class="row">' +
      '<button id="partial-cancel" class="ctl" value="cancel">Cancel</button>' +
      '<button id="partial-yes" class="ctl start" value="yes">Scan the reachable part</button></div>';
    document.body.append(dialog);
  }
  const d = dialog;
  (d.querySelector("#partial-question") as HTMLElement).textContent = question;
  return new Promise((resolve) => {
    const done = (yes: boolean) => {
      d.removeEventListener("close", onClose);
      if (d.open) d.close();
      resolve(yes);
    };
    const onClose = () => done(false);
    (d.querySelector("#partial-yes") as HTMLButtonElement).onclick = () => done(true);
    (d.querySelector("#partial-cancel") as HTMLButtonElement).onclick = () => done(false);
    d.addEventListener("close", onClose);
    d.showModal();
  });
}
