/** Numbers and units as the cockpit shows them. */

/** A value with a fixed number of decimals, or a dash when there is none. */
export function fixed(value, decimals = 0) {
  return value == null || !Number.isFinite(value) ? "—" : value.toFixed(decimals);
}

export function percent(fraction) {
  return `${Math.round((fraction ?? 0) * 100)} %`;
}

/** Build an element: el("td", {className: "x"}, "text", child, ...). */
export function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(props)) {
    if (key === "dataset") Object.assign(node.dataset, value);
    else if (key.startsWith("aria-") || key === "role" || key === "for") node.setAttribute(key, value);
    else node[key] = value;
  }
  node.append(...children.filter((c) => c != null).map((c) => (c instanceof Node ? c : String(c))));
  return node;
}
