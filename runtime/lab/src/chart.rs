//! Line charts as PNG without a plotting dependency: panels in a grid, each titled, with
//! its y range and x extent written in a 3×5 pixel font, several coloured lines per panel
//! and a legend.

use std::path::Path;

/// One panel: a title and its lines (label, points).
pub struct Panel {
    pub title: String,
    pub lines: Vec<(String, Vec<(f64, f64)>)>,
}

/// One line per panel (the common case).
pub struct Series {
    pub title: String,
    pub points: Vec<(f64, f64)>,
}

const PALETTE: [[u8; 3]; 6] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [80, 80, 80],
];

fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_lowercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'a' => [2, 5, 7, 5, 5],
        'b' => [6, 5, 6, 5, 6],
        'c' => [3, 4, 4, 4, 3],
        'd' => [6, 5, 5, 5, 6],
        'e' => [7, 4, 6, 4, 7],
        'f' => [7, 4, 6, 4, 4],
        'g' => [3, 4, 5, 5, 3],
        'h' => [5, 5, 7, 5, 5],
        'i' => [7, 2, 2, 2, 7],
        'j' => [1, 1, 1, 5, 2],
        'k' => [5, 5, 6, 5, 5],
        'l' => [4, 4, 4, 4, 7],
        'm' => [5, 7, 7, 5, 5],
        'n' => [6, 5, 5, 5, 5],
        'o' => [2, 5, 5, 5, 2],
        'p' => [6, 5, 6, 4, 4],
        'q' => [2, 5, 5, 6, 3],
        'r' => [6, 5, 6, 5, 5],
        's' => [3, 4, 2, 1, 6],
        't' => [7, 2, 2, 2, 2],
        'u' => [5, 5, 5, 5, 7],
        'v' => [5, 5, 5, 5, 2],
        'w' => [5, 5, 7, 7, 5],
        'x' => [5, 5, 2, 5, 5],
        'y' => [5, 5, 2, 2, 2],
        'z' => [7, 1, 2, 4, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        ':' => [0, 2, 0, 2, 0],
        '+' => [0, 2, 7, 2, 0],
        '/' => [1, 1, 2, 4, 4],
        '(' => [2, 4, 4, 4, 2],
        ')' => [2, 1, 1, 1, 2],
        '_' => [0, 0, 0, 0, 7],
        '%' => [5, 1, 2, 4, 5],
        '=' => [0, 7, 0, 7, 0],
        _ => [0; 5],
    }
}

struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: isize, y: isize, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = 3 * (y as usize * self.w + x as usize);
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    fn text(&mut self, x: usize, y: usize, s: &str, scale: usize, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                self.put(
                                    (x + k * 4 * scale + col * scale + dx) as isize,
                                    (y + row * scale + dy) as isize,
                                    c,
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            self.put(x.round() as isize, y.round() as isize, c);
            self.put(x.round() as isize, y.round() as isize + 1, c);
        }
    }
}

/// Short numbers for axis labels.
pub fn fmt_num(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1e4 {
        format!("{:.0}k", v / 1e3)
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.2}")
    } else if a >= 1e-3 {
        format!("{v:.4}")
    } else {
        format!("{v:.1e}")
    }
}

/// Draws `panels` in a grid of `columns`, 360×220 px each.
pub fn draw(panels: &[Panel], columns: usize) -> (Vec<u8>, u32, u32) {
    let (pw, ph) = (360usize, 220usize);
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let mut c = Canvas {
        w: pw * columns,
        h: ph * rows,
        rgb: vec![255; pw * columns * ph * rows * 3],
    };
    for (i, p) in panels.iter().enumerate() {
        let (ox, oy) = ((i % columns) * pw, (i / columns) * ph);
        c.text(ox + 10, oy + 6, &p.title, 2, [0, 0, 0]);
        let (l, r, t, b) = (ox + 60, ox + pw - 12, oy + 28, oy + ph - 24);
        let grey = [150, 150, 150];
        for x in l..=r {
            c.put(x as isize, t as isize, grey);
            c.put(x as isize, b as isize, grey);
        }
        for y in t..=b {
            c.put(l as isize, y as isize, grey);
            c.put(r as isize, y as isize, grey);
        }
        let pts = p.lines.iter().flat_map(|(_, v)| v.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if x0 > x1 {
            c.text(l + 10, t + 20, "no data", 2, grey);
            continue;
        }
        if y1 - y0 < 1e-12 {
            y0 -= 0.5;
            y1 += 0.5;
        }
        if x1 - x0 < 1e-12 {
            x1 = x0 + 1.0;
        }
        c.text(ox + 4, t, &fmt_num(y1), 1, [0, 0, 0]);
        c.text(ox + 4, b - 5, &fmt_num(y0), 1, [0, 0, 0]);
        c.text(l, b + 6, &fmt_num(x0), 1, [0, 0, 0]);
        let xl = fmt_num(x1);
        c.text(r - 4 * xl.len(), b + 6, &xl, 1, [0, 0, 0]);
        let sx = |x: f64| l as f64 + (x - x0) / (x1 - x0) * (r - l) as f64;
        let sy = |y: f64| b as f64 - (y - y0) / (y1 - y0) * (b - t) as f64;
        for (k, (label, v)) in p.lines.iter().enumerate() {
            let colour = PALETTE[k % PALETTE.len()];
            for w in v.windows(2) {
                c.line((sx(w[0].0), sy(w[0].1)), (sx(w[1].0), sy(w[1].1)), colour);
            }
            if v.len() == 1 {
                c.put(sx(v[0].0) as isize, sy(v[0].1) as isize, colour);
            }
            if p.lines.len() > 1 {
                c.text(l + 6, t + 6 + k * 10, label, 1, colour);
            }
        }
    }
    (c.rgb, (pw * columns) as u32, (ph * rows) as u32)
}

pub fn panels_png(path: &Path, series: &[Series], columns: usize) -> anyhow::Result<()> {
    let panels: Vec<Panel> = series
        .iter()
        .map(|s| Panel {
            title: s.title.clone(),
            lines: vec![(String::new(), s.points.clone())],
        })
        .collect();
    multi_png(path, &panels, columns)
}

pub fn multi_png(path: &Path, panels: &[Panel], columns: usize) -> anyhow::Result<()> {
    let (rgb, w, h) = draw(panels, columns);
    Ok(vantage_runtime::files::write_png_rgb(path, &rgb, w, h)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_lines_titles_and_empty_panels() {
        let panels = vec![
            Panel {
                title: "mean return".into(),
                lines: vec![("a".into(), vec![(0.0, 1.0), (10.0, 3.0)])],
            },
            Panel {
                title: "none".into(),
                lines: vec![],
            },
        ];
        let (rgb, w, h) = draw(&panels, 2);
        assert_eq!((w, h), (720, 220));
        let blue = rgb.chunks(3).filter(|p| *p == PALETTE[0]).count();
        assert!(blue > 200, "the line is drawn: {blue} pixels");
        let black = rgb.chunks(3).filter(|p| *p == [0, 0, 0]).count();
        assert!(black > 100, "titles and labels are drawn: {black}");
        assert_eq!(fmt_num(25000.0), "25k");
        assert_eq!(fmt_num(0.25), "0.2500");
    }
}
