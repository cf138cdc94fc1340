// Sortable tables of the HTML report (harness/report/html.py writes this file beside the
// pages): a click on a header of a table.sortable sorts its rows by that column, numbers
// as numbers (the leading number of "45.2 ± 1.3"), text as text; a second click reverses.
(function () {
  "use strict";
  function key(cell) {
    var text = cell.textContent.trim(), number = parseFloat(text.replace("−", "-"));
    return isNaN(number) ? text.toLowerCase() : number;
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    table.querySelectorAll("thead th").forEach(function (header, column) {
      header.title = "click to sort";
      header.style.cursor = "pointer";
      header.addEventListener("click", function () {
        var body = table.tBodies[0], rows = Array.from(body.rows);
        var down = header.dataset.sorted === "up";
        table.querySelectorAll("thead th").forEach(function (h) { delete h.dataset.sorted; });
        header.dataset.sorted = down ? "down" : "up";
        rows.sort(function (a, b) {
          var x = key(a.cells[column]), y = key(b.cells[column]);
          var order = typeof x === typeof y ? (x < y ? -1 : x > y ? 1 : 0) : typeof x === "number" ? -1 : 1;
          return down ? -order : order;
        });
        rows.forEach(function (row) { body.appendChild(row); });
      });
    });
  });
})();
