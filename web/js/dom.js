// Small DOM builders shared by the side panel's lists.

/** A visibility checkbox and its label with a colour swatch (the scouts' and the paths' lists).
 * Returns [checkbox, label]; `onToggle(checked)` runs when the operator changes it. */
export function swatchToggle({ id, testid, checked, color, text, onToggle }) {
  const box = document.createElement("input");
  Object.assign(box, { type: "checkbox", id, checked });
  box.dataset.testid = testid;
  box.addEventListener("change", () => onToggle(box.checked));
  const label = document.createElement("label");
  label.htmlFor = id;
  label.className = "check";
  const sw = document.createElement("span");
  sw.className = "swatch";
  sw.style.background = color;
  label.append(sw, document.createTextNode(text));
  return [box, label];
}
