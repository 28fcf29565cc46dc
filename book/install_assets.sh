#!/usr/bin/env bash
# Install the JavaScript that the static book pages serve themselves, so that no
# page needs the network: MathJax (equations), RequireJS and the Jupyter widgets
# HTML manager (sliders embedded in the pages).
#
# The versions are pinned exactly in book/package.json and book/package-lock.json;
# `npm ci` installs them into build/npm/ (ignored by git) and the files the pages
# load are copied into book/_static/vendor/ (also ignored), which Sphinx copies
# into the built site. Run from anywhere; does nothing when already up to date.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

npm_dir=build/npm
vendor=book/_static/vendor
stamp="$vendor/.installed"

# The stamp holds a hash of everything that decides the vendor folder's content.
want=$(cat book/package.json book/package-lock.json book/install_assets.sh | sha256sum | cut -d' ' -f1)
if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    echo "install_assets: $vendor is up to date"
    exit 0
fi

if ! command -v npm >/dev/null 2>&1; then
    echo "install_assets: npm is needed (Debian: apt-get install npm)" >&2
    exit 1
fi

mkdir -p "$npm_dir"
cp book/package.json book/package-lock.json "$npm_dir/"
# No package runs an install script: the files we need are in the tarballs.
(cd "$npm_dir" && npm ci --ignore-scripts --no-audit --no-fund --loglevel=error)

modules="$npm_dir/node_modules"
tmp="$npm_dir/vendor.tmp" # assembled here, then moved into place
rm -rf "$tmp"
hm_dest="$tmp/@jupyter-widgets/html-manager/dist"
mkdir -p "$tmp/mathjax/output" "$tmp/requirejs" "$hm_dest"

# MathJax 3: the combined TeX/MathML + CommonHTML component and the pieces it
# loads on demand (TeX extensions, fonts, menu, accessibility, speech rules).
mj="$modules/mathjax"
cp "$mj/LICENSE" "$mj/es5/tex-mml-chtml.js" "$tmp/mathjax/"
cp -r "$mj/es5/a11y" "$mj/es5/adaptors" "$mj/es5/input" "$mj/es5/sre" "$mj/es5/ui" \
    "$tmp/mathjax/"
cp -r "$mj/es5/output/chtml" "$mj/es5/output/chtml.js" "$tmp/mathjax/output/"

# RequireJS: the AMD loader that embed-amd.js defines its modules with.
cp "$modules/requirejs/require.js" "$modules/requirejs/README.md" "$tmp/requirejs/"

# The widgets HTML manager. embed-amd.js bundles @jupyter-widgets/base, controls
# and output, so the standard widgets render without loading anything else. Its
# CSS (Font Awesome 5, whose .fas rule also restyles the theme's buttons on a
# widget page) finds the font files beside the URL of the AMD module that
# carries it, under RequireJS's base folder (_static/vendor/, set by
# _static/widgets-offline.js): @jupyter-widgets/ for the modules
# @jupyter-widgets/base, controls and html-manager, and
# @jupyter-widgets/html-manager/dist/ for .../dist/libembed-amd; hence the npm
# layout here, and the fonts in both folders.
hm="$modules/@jupyter-widgets/html-manager"
cp "$hm/dist/embed-amd.js" "$hm/dist/embed.js.LICENSE.txt" "$hm_dest/"
find "$hm/dist" -maxdepth 1 -type f \
    \( -name '*.woff2' -o -name '*.woff' -o -name '*.ttf' -o -name '*.eot' -o -name '*.svg' \) \
    -exec cp {} "$hm_dest/" \; -exec cp {} "$tmp/@jupyter-widgets/" \;

# Record what was installed, for the curious reader of the built site.
for pkg in mathjax requirejs @jupyter-widgets/html-manager; do
    version=$(node -p 'require(process.argv[1]).version' "$PWD/$modules/$pkg/package.json")
    echo "$pkg@$version"
done >"$tmp/VERSIONS.txt"

rm -rf "$vendor"
mv "$tmp" "$vendor"
echo "$want" >"$stamp"
echo "install_assets: installed into $vendor: $(tr '\n' ' ' <"$vendor/VERSIONS.txt")"
