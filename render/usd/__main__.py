"""``python -m render.usd FILE...``: run OpenUSD's validators over USD files."""

from .validate import main

raise SystemExit(main())
