// dsbench report: sortable tables, a job filter and a picture viewer; inlined, no libraries.
(function () {
  "use strict";

  // -- sorting: a header click sorts by that column (numbers by value, text alphabetically);
  // a cell without data-v (no value) stays last in either direction; ties keep their order
  function key(cell, numeric) {
    if (!cell || !cell.hasAttribute("data-v")) return null;
    var v = cell.getAttribute("data-v");
    if (!numeric) return v.toLowerCase();
    var x = parseFloat(v);
    return isNaN(x) ? null : x;
  }

  function sortBy(table, col, dir) {
    var th = table.tHead.rows[0].cells[col];
    var numeric = th.getAttribute("data-type") !== "text";
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows).map(function (row, i) {
      return { row: row, i: i, k: key(row.cells[col], numeric) };
    });
    rows.sort(function (a, b) {
      if (a.k === null || b.k === null) {
        return a.k === b.k ? a.i - b.i : (a.k === null ? 1 : -1);
      }
      var c = a.k < b.k ? -1 : a.k > b.k ? 1 : 0;
      return c === 0 ? a.i - b.i : c * dir;
    });
    rows.forEach(function (r) { body.appendChild(r.row); });
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (h) { h.setAttribute("aria-sort", "none"); });
    th.setAttribute("aria-sort", dir > 0 ? "ascending" : "descending");
  }

  document.querySelectorAll("table.sortable").forEach(function (table) {
    if (!table.tHead) return;
    Array.prototype.forEach.call(table.tHead.rows[0].cells, function (th, col) {
      function go() {
        var now = th.getAttribute("aria-sort");
        // first click: the natural order of the column (text A→Z, numbers low→high)
        sortBy(table, col, now === "ascending" ? -1 : 1);
      }
      th.addEventListener("click", go);
      th.addEventListener("keydown", function (e) { if (e.key === "Enter" || e.key === " ") { e.preventDefault(); go(); } });
    });
  });

  // -- the jobs filter: rows whose text holds every word typed
  document.querySelectorAll("input.filter").forEach(function (input) {
    var table = document.getElementById(input.getAttribute("data-table"));
    if (!table || !table.tBodies || !table.tBodies.length) return;
    input.addEventListener("input", function () {
      var words = input.value.toLowerCase().split(/\s+/).filter(Boolean);
      Array.prototype.forEach.call(table.tBodies[0].rows, function (row) {
        var text = row.textContent.toLowerCase();
        row.hidden = !words.every(function (w) { return text.indexOf(w) >= 0; });
      });
    });
  });

  // -- the picture viewer: a thumbnail opens its full-size picture; Esc closes, arrows step
  var box = document.getElementById("lightbox");
  if (!box) return;
  var img = box.querySelector("img"), cap = box.querySelector(".cap");
  var links = Array.prototype.slice.call(document.querySelectorAll("a.zoom"));
  var at = -1;
  function show(i) {
    if (i < 0 || i >= links.length) return;
    at = i;
    img.src = links[i].getAttribute("href");
    img.alt = links[i].getAttribute("data-caption") || "";
    cap.textContent = img.alt;
    box.hidden = false;
  }
  function hide() { box.hidden = true; img.removeAttribute("src"); at = -1; }
  links.forEach(function (a, i) {
    a.addEventListener("click", function (e) {
      if (e.ctrlKey || e.metaKey || e.shiftKey || e.button !== 0) return;  // a new tab as usual
      e.preventDefault();
      show(i);
    });
  });
  box.addEventListener("click", function (e) { if (e.target !== img) hide(); });
  document.addEventListener("keydown", function (e) {
    if (box.hidden) return;
    if (e.key === "Escape") hide();
    else if (e.key === "ArrowRight") show(at + 1);
    else if (e.key === "ArrowLeft") show(at - 1);
  });
})();
