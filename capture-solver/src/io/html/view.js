(function () {
  var d = JSON.parse(document.getElementById('view3d-data').textContent);
  var cv = document.getElementById('view3d-canvas');
  var ctx = cv.getContext('2d');
  var slider = document.getElementById('view3d-frame');
  var az = document.getElementById('view3d-az');
  var label = document.getElementById('view3d-label');
  var lo = [1e18, 1e18, 1e18], hi = [-1e18, -1e18, -1e18];
  function grow(a, n) {
    for (var i = 0; i + 2 < a.length; i += n) {
      if (a[i] === null) continue;
      for (var k = 0; k < 3; k++) { lo[k] = Math.min(lo[k], a[i + k]); hi[k] = Math.max(hi[k], a[i + k]); }
    }
  }
  d.m.forEach(function (f) { grow(f, 4); });
  d.j.forEach(function (f) { grow(f, 3); });
  if (lo[0] > hi[0]) { lo = [0, 0, 0]; hi = [1000, 1000, 1000]; }
  lo[2] = Math.min(lo[2], 0);
  var c = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
  var span = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1000);
  var el = 20 * Math.PI / 180;
  function proj(x, y, z, a) {
    var dx = x - c[0], dy = y - c[1], dz = z - c[2];
    var u = dx * Math.cos(a) + dy * Math.sin(a);
    var v = -dx * Math.sin(a) + dy * Math.cos(a);
    var s = 0.9 * Math.min(cv.width, cv.height) / span;
    return [cv.width / 2 + u * s, cv.height / 2 - (dz * Math.cos(el) + v * Math.sin(el)) * s];
  }
  function draw() {
    var k = Number(slider.value), a = Number(az.value) * Math.PI / 180;
    ctx.fillStyle = '#ffffff'; ctx.fillRect(0, 0, cv.width, cv.height);
    ctx.strokeStyle = '#dddddd'; ctx.lineWidth = 1;
    var g0 = Math.floor((c[0] - span) / 1000) * 1000, g1 = Math.ceil((c[0] + span) / 1000) * 1000;
    var h0 = Math.floor((c[1] - span) / 1000) * 1000, h1 = Math.ceil((c[1] + span) / 1000) * 1000;
    for (var gx = g0; gx <= g1; gx += 1000) { var p = proj(gx, h0, 0, a), q = proj(gx, h1, 0, a); ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke(); }
    for (var gy = h0; gy <= h1; gy += 1000) { var p2 = proj(g0, gy, 0, a), q2 = proj(g1, gy, 0, a); ctx.beginPath(); ctx.moveTo(p2[0], p2[1]); ctx.lineTo(q2[0], q2[1]); ctx.stroke(); }
    var j = d.j[k] || [];
    ctx.strokeStyle = '#000000'; ctx.lineWidth = 3;
    d.e.forEach(function (e) {
      var A = e[0] * 3, B = e[1] * 3;
      if (j[A] === null || j[B] === null || j[A] === undefined || j[B] === undefined) return;
      var p = proj(j[A], j[A + 1], j[A + 2], a), q = proj(j[B], j[B + 1], j[B + 2], a);
      ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
    });
    ctx.fillStyle = '#000000';
    for (var i = 0; i + 2 < j.length; i += 3) {
      if (j[i] === null) continue;
      var pj = proj(j[i], j[i + 1], j[i + 2], a); ctx.beginPath(); ctx.arc(pj[0], pj[1], 4, 0, 2 * Math.PI); ctx.fill();
    }
    var m = d.m[k] || [], colours = ['#0072B2', '#E69F00', '#999999'];
    for (var n = 0; n + 3 < m.length; n += 4) {
      var pm = proj(m[n], m[n + 1], m[n + 2], a);
      ctx.fillStyle = colours[m[n + 3]] || '#999999'; ctx.beginPath(); ctx.arc(pm[0], pm[1], 3.5, 0, 2 * Math.PI); ctx.fill();
    }
    var f = d.frames[k];
    label.textContent = 'frame ' + (f === undefined ? '-' : f) + (d.rate > 0 && f !== undefined ? ' (' + (f / d.rate).toFixed(2) + ' s)' : '') + ', ' + (m.length / 4) + ' markers';
  }
  slider.addEventListener('input', draw);
  az.addEventListener('input', draw);
  draw();
})();
