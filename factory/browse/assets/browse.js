// The grasp gallery's filters and detail view. Every tile is in the page; filtering only hides tiles, so the page
// works from a file:// URL with no server and no data to fetch.
"use strict";

(function () {
  const tiles = Array.from(document.querySelectorAll("#gallery .tile"));
  const label = document.getElementById("filter-label");
  const family = document.getElementById("filter-family");
  const object = document.getElementById("filter-object");
  const eps = document.getElementById("filter-eps");
  const collision = document.getElementById("filter-collision");
  const shown = document.getElementById("shown");
  const detail = document.getElementById("detail");

  function visible(tile) {
    const d = tile.dataset;
    if (label.value === "positive" && d.positive !== "1") return false;
    if (label.value === "negative" && d.positive !== "0") return false;
    if (family.value !== "all" && d.family !== family.value) return false;
    const wanted = object.value.trim().toLowerCase();
    if (wanted && !d.object.toLowerCase().startsWith(wanted)) return false;
    const low = parseFloat(eps.value);
    if (!Number.isNaN(low) && !(parseFloat(d.epsilon) >= low)) return false;
    if (collision.checked && d.collisionFree !== "1") return false;
    return true;
  }

  function apply() {
    let count = 0;
    for (const tile of tiles) {
      const show = visible(tile);
      tile.hidden = !show;
      count += show ? 1 : 0;
    }
    shown.value = count + " of " + tiles.length + " shown";
  }

  function show(tile) {
    const d = tile.dataset;
    const fields = {
      index: "#" + d.index,
      object: d.object,
      family: d.family,
      pose: d.pose === "" ? "–" : d.pose,
      epsilon: parseFloat(d.epsilon).toPrecision(4),
      label: d.positive === "1" ? "positive" : "negative",
      collision: d.collisionFree === "1" ? "yes" : "no",
      depth: (parseFloat(d.depth) * 1000).toFixed(1) + " mm",
    };
    for (const [name, value] of Object.entries(fields)) {
      detail.querySelector('[data-field="' + name + '"]').textContent = value;
    }
    detail.hidden = false;
    for (const t of tiles) t.classList.toggle("selected", t === tile);
  }

  for (const control of [label, family, object, eps, collision]) {
    control.addEventListener("input", apply);
    control.addEventListener("change", apply);
  }
  for (const tile of tiles) {
    tile.addEventListener("click", () => show(tile));
    tile.addEventListener("keydown", (event) => {
      if (event.key === "Enter") show(tile);
    });
  }
  apply();
})();
