"""Content-versioned names of the dashboard's scripts and styles (app.dashboard.assets)."""
from __future__ import annotations

import gzip
import hashlib
from pathlib import Path

import pytest

from app.dashboard.assets import HASH_DIGITS, Assets, assets_of
from app.dashboard.pages import FRONTEND_DIR


def _frontend(root: Path, api_js: str = "export const x = 1;\n") -> Path:
    (root / "js").mkdir(parents=True)
    (root / "css").mkdir()
    (root / "vendor").mkdir()
    (root / "js" / "api.js").write_text(api_js)
    (root / "js" / "plots.js").write_text('import { x } from "./api.js";\nexport const y = x;\n')
    (root / "js" / "page.js").write_text('import { x } from "./api.js";\n'
                                         'import { y } from "./plots.js";\n'
                                         'import("./plots.js");\nimport "./missing.js";\n')
    (root / "css" / "app.css").write_text("body { color: #111; }\n")
    (root / "vendor" / "lib-1.0.js").write_text("// third party\n")
    (root / "page.html").write_text(
        '<link rel="stylesheet" href="/static/css/app.css">\n'
        '<script src="/static/vendor/lib-1.0.js"></script>\n'
        '<script type="module" src="/static/js/page.js"></script>\n')
    return root


def test_names_carry_the_hash_of_the_served_bytes(tmp_path: Path) -> None:
    assets = Assets(_frontend(tmp_path / "a"))
    assert set(assets.names) == {"js/api.js", "js/plots.js", "js/page.js", "css/app.css"}
    for plain, name in assets.names.items():
        asset = assets.files[name]
        digest = hashlib.sha256(asset.body).hexdigest()[:HASH_DIGITS]
        stem, ext = plain.rsplit(".", 1)
        assert name == f"{stem}.{digest}.{ext}"
        assert gzip.decompress(asset.gzipped) == asset.body
    page = assets.files[assets.names["js/page.js"]].body.decode()
    api, plots = (Path(assets.names[p]).name for p in ("js/api.js", "js/plots.js"))
    assert f'from "./{api}"' in page and f'from "./{plots}"' in page
    assert f'import("./{plots}")' in page
    assert 'import "./missing.js"' in page  # not ours: left as written


def test_a_changed_module_renames_every_module_and_page_that_imports_it(tmp_path: Path) -> None:
    one = Assets(_frontend(tmp_path / "one"))
    two = Assets(_frontend(tmp_path / "two", api_js="export const x = 2;\n"))
    for name in ("js/api.js", "js/plots.js", "js/page.js"):
        assert one.names[name] != two.names[name]
    assert one.names["css/app.css"] == two.names["css/app.css"]
    page_one, page_two = one.page("page.html"), two.page("page.html")
    assert page_one.etag != page_two.etag
    html = page_one.body.decode()
    assert f'src="/static/{one.names["js/page.js"]}"' in html
    assert f'href="/static/{one.names["css/app.css"]}"' in html
    assert 'src="/static/vendor/lib-1.0.js"' in html  # versioned by its own name


def test_an_import_cycle_is_refused(tmp_path: Path) -> None:
    root = _frontend(tmp_path / "c")
    (root / "js" / "api.js").write_text('import { y } from "./plots.js";\nexport const x = 1;\n')
    with pytest.raises(ValueError, match="import cycle"):
        Assets(root)


def test_every_page_of_the_dashboard_names_only_versioned_own_files() -> None:
    assets = assets_of(FRONTEND_DIR)
    pages = sorted(p.name for p in FRONTEND_DIR.glob("*.html"))
    assert "patient.html" in pages and "session.html" in pages
    for name in pages:
        html = assets.page(name).body.decode()
        for plain in assets.names:
            assert f"/static/{plain}\"" not in html, (name, plain)
    for asset in assets.files.values():
        if asset.path.endswith(".js"):
            text = asset.body.decode()
            for plain in assets.names:
                assert f'"./{Path(plain).name}"' not in text, (asset.path, plain)
