// Sortable tables (cogsym.campaign.report_html): a click on a column's head sorts the rows by it, again for the
// other way. A column whose every cell has data-v sorts by number (NaN last), any other by its text.
"use strict";
(function () {
  function sortBy(table, col, th) {
    const dir = th.getAttribute("aria-sort") === "ascending" ? "descending" : "ascending";
    for (const h of table.tHead.rows[0].cells) h.removeAttribute("aria-sort");
    th.setAttribute("aria-sort", dir);
    const body = table.tBodies[0], rows = Array.from(body.rows);
    const numeric = rows.every((r) => r.cells[col] && r.cells[col].dataset.v !== undefined);
    const sign = dir === "ascending" ? 1 : -1;
    rows.sort((a, b) => {
      if (numeric) {
        const x = parseFloat(a.cells[col].dataset.v), y = parseFloat(b.cells[col].dataset.v);
        if (isNaN(x) || isNaN(y)) return isNaN(x) - isNaN(y);  // NaN last either way
        return sign * (x - y);
      }
      return sign * a.cells[col].textContent.localeCompare(b.cells[col].textContent, undefined, { numeric: true });
    });
    for (const r of rows) body.appendChild(r);
  }
  for (const table of document.querySelectorAll("table.sortable")) {
    Array.from(table.tHead.rows[0].cells).forEach((th, col) => {
      th.tabIndex = 0;
      th.title = "sort by this column";
      th.addEventListener("click", () => sortBy(table, col, th));
      th.addEventListener("keydown", (e) => { if (e.key === "Enter") sortBy(table, col, th); });
    });
  }
  document.body.dataset.ready = "true";
})();
