/** What the server said: its refusals shown to the user in its own words, beside the control and as a toast. */

const TOAST_MS = 8000;

export function toast(message, isError = true) {
  const box = document.getElementById("toasts");
  const item = document.createElement("div");
  item.className = isError ? "toast error" : "toast";
  item.setAttribute("role", isError ? "alert" : "status");
  item.textContent = message;
  box.append(item);
  while (box.children.length > 4) box.firstElementChild.remove();
  setTimeout(() => item.remove(), TOAST_MS);
}

/** Run an API call; a refusal goes to `where` (an element beside the control) and a toast. */
export async function act(call, where = null) {
  if (where) where.textContent = "";
  try {
    return await call();
  } catch (error) {
    if (where) {
      where.textContent = error.message;
      where.classList.add("error");
    }
    toast(error.message);
    return undefined;
  }
}
