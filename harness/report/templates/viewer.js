// The harness's 3D scan viewer (harness/report/viewer.py writes this file beside the pages).
// Reads the scan from the JSON in #scan-data's data-scan attribute, draws one plotly trace per class (or error
// kind) and per layer, and shows one layer at a time; the legend toggles traces.
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("scan-data").dataset.scan);

  function decode(text, Type) {
    var raw = atob(text), bytes = new Uint8Array(raw.length);
    for (var i = 0; i < raw.length; i++) bytes[i] = raw.charCodeAt(i);
    return new Type(bytes.buffer);
  }
  var xyz = decode(data.xyz, Float32Array);
  var labels = { truth: decode(data.truth, Int16Array), prediction: decode(data.prediction, Int16Array) };
  var n = data.drawn;

  // name shown in the legend: text, never markup (plotly reads a few tags in names)
  function text(name) {
    return String(name).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
  }
  function trace(layer, name, colour, keep) {
    var x = [], y = [], z = [];
    for (var i = 0; i < n; i++) {
      if (keep(i)) { x.push(xyz[3 * i]); y.push(xyz[3 * i + 1]); z.push(xyz[3 * i + 2]); }
    }
    return {
      type: "scatter3d", mode: "markers", name: text(name) + " (" + x.length + ")",
      x: x, y: y, z: z, meta: layer, visible: layer === "truth",
      marker: { size: 1.6, color: colour }, hoverinfo: "name",
    };
  }
  var traces = [];
  ["truth", "prediction"].forEach(function (layer) {
    var ids = labels[layer];
    data.classes.forEach(function (name, k) {
      traces.push(trace(layer, name, data.colours[k], function (i) { return ids[i] === k; }));
    });
    traces.push(trace(layer, "unscored", data.unscored, function (i) { return ids[i] < 0; }));
  });
  var truth = labels.truth, predicted = labels.prediction;
  var kinds = {
    correct: function (i) { return truth[i] >= 0 && truth[i] === predicted[i]; },
    wrong: function (i) { return truth[i] >= 0 && truth[i] !== predicted[i]; },
    unscored: function (i) { return truth[i] < 0; },
  };
  Object.keys(kinds).forEach(function (kind) {
    traces.push(trace("errors", kind, data.errors[kind], kinds[kind]));
  });
  // a trace with no point would only clutter the legend
  traces = traces.filter(function (t) { return t.x.length > 0; });

  var plot = document.getElementById("viewer");
  var layout = {
    paper_bgcolor: "#000", font: { color: "#ddd" }, margin: { l: 0, r: 0, t: 0, b: 0 },
    // top left: plotly's tool bar sits top right
    legend: { itemsizing: "constant", bgcolor: "rgba(0,0,0,0.5)", x: 0.01, y: 0.99, xanchor: "left" },
    scene: {
      aspectmode: "data", bgcolor: "#000",
      xaxis: { title: { text: "x (m)" }, color: "#aaa" },
      yaxis: { title: { text: "y (m)" }, color: "#aaa" },
      zaxis: { title: { text: "z (m)" }, color: "#aaa" },
      camera: { eye: { x: -0.9, y: 0, z: 0.6 } },
    },
  };
  Plotly.newPlot(plot, traces, layout, { displaylogo: false, responsive: true }).then(function () {
    plot.dataset.ready = "truth";
  });

  function show(layer) {
    Plotly.restyle(plot, { visible: traces.map(function (t) { return t.meta === layer; }) }).then(
      function () { plot.dataset.ready = layer; }
    );
    document.querySelectorAll("button[data-layer]").forEach(function (b) {
      b.setAttribute("aria-pressed", String(b.dataset.layer === layer));
    });
  }
  document.querySelectorAll("button[data-layer]").forEach(function (button) {
    button.addEventListener("click", function () { show(button.dataset.layer); });
  });
})();
