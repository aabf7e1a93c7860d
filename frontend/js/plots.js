// Draw server-built Plotly figure JSON (app/dashboard/figures.py) as it is.
// plotly.min.js is served by this service from the installed plotly package.

const CONFIG = {
  responsive: true,
  displaylogo: false,
  showLink: false,
  showSendToCloud: false,
  showEditInChartStudio: false,
  modeBarButtonsToRemove: ["lasso2d", "select2d"],
  toImageButtonOptions: { format: "png", scale: 2 },
};

export async function drawFigure(node, figure) {
  node.classList.remove("loading");
  await window.Plotly.react(node, figure.data || [], figure.layout || {}, CONFIG);
  node.dataset.ready = "1";
  return node;
}
