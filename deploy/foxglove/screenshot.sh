#!/usr/bin/env bash
# deploy/foxglove/screenshot.sh: a PNG of an episode MCAP as Lichtblick (the open-source fork of
# Foxglove Studio) shows it with deploy/foxglove/layout.json, rendered in headless Chromium.
# Not run by CI or `make test`; it needs Debian (apt), npm and node >= 20.
#
#   deploy/foxglove/screenshot.sh setup
#       Installs exactly: the Debian package `chromium` (apt-get update; apt-get install -y
#       chromium), and with
#       npm into $VIEWER_DIR: puppeteer-core@26.2.0 ($VIEWER_DIR/driver) and
#       @yarnpkg/cli-dist@4.17.0 ($VIEWER_DIR/tools, the yarn Lichtblick's build asks for).
#   deploy/foxglove/screenshot.sh build SRC
#       Builds the Lichtblick web app from SRC, a Lichtblick source tree (the
#       lichtblick-suite/lichtblick repository; v1.28.1 was used), into
#       $VIEWER_DIR/lichtblick/web/.webpack. No npm package ships a web build: @lichtblick/suite
#       holds only the extension API types. Copies SRC to $VIEWER_DIR/lichtblick, installs its
#       dependencies there with yarn (from the npm registry npm is configured with, install
#       scripts skipped) and runs its `web:build:prod` with these changes to the copy:
#         - a dependency version the registry lacks is replaced by its newest version there
#           (`resolutions` in package.json);
#         - the type-check plugin (ForkTsChecker) and source maps are left out of the build
#           (type errors from those replacements would stop it; both cost minutes);
#         - @lichtblick/tsconfig gets "ignoreDeprecations": "6.0" where it lacks it (TypeScript 6).
#       About 2 min for the build, plus the download of about 1.2 GB of node_modules.
#   deploy/foxglove/screenshot.sh shot EPISODE.mcap [OUT.png] [TIME_S]
#       Serves the build, EPISODE.mcap and the layout on 127.0.0.1 (a free port), opens
#         /?ds=remote-file&ds.url=.../episode.mcap&layoutUrl=.../layout.json&time=TIME_S
#       in headless Chromium (screenshot.cjs, via puppeteer-core), waits until the file has
#       been read and the panels have drawn, and saves a 1600 x 900 PNG.
#       OUT defaults to docs/img/foxglove-replay.png, TIME_S (seconds on the MCAP's clock) to
#       0.5 s before its last message. 13 to 30 s on 2 CPU cores.
#
# Environment: VIEWER_DIR (default /work/viewer; outside the repository), LAYOUT (default
# deploy/foxglove/layout.json), CHROMIUM (default /usr/bin/chromium), WIDTH, HEIGHT.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO="$(cd "$HERE/../.." && pwd)"
VIEWER_DIR="${VIEWER_DIR:-/work/viewer}"
LAYOUT="${LAYOUT:-$HERE/layout.json}"
CHROMIUM="${CHROMIUM:-/usr/bin/chromium}"
WEB="$VIEWER_DIR/lichtblick/web/.webpack"
YARN_JS="$VIEWER_DIR/tools/node_modules/@yarnpkg/cli-dist/bin/yarn.js"

usage() { sed -n '2,33p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 2; }
die() { echo "screenshot.sh: $*" >&2; exit 1; }

cmd_setup() {
  apt-get update
  apt-get install -y chromium
  mkdir -p "$VIEWER_DIR/driver" "$VIEWER_DIR/tools"
  npm install --prefix "$VIEWER_DIR/driver" --no-save --no-package-lock puppeteer-core@26.2.0
  npm install --prefix "$VIEWER_DIR/tools" --no-save --no-package-lock @yarnpkg/cli-dist@4.17.0
}

yarn_in() {  # yarn_in DIR ARGS...: the npm-installed yarn, ignoring the repo's corepack wrapper
  local dir="$1"; shift
  [[ -f "$YARN_JS" ]] || die "no yarn at $YARN_JS: run '$0 setup' first"
  (cd "$dir" && YARN_IGNORE_PATH=1 YARN_ENABLE_TELEMETRY=0 \
     YARN_NPM_REGISTRY_SERVER="$(npm config get registry | sed 's:/*$::')" \
     ELECTRON_SKIP_BINARY_DOWNLOAD=1 PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 HUSKY=0 \
     NODE_OPTIONS=--max-old-space-size=8192 \
     TS_NODE_TRANSPILE_ONLY=1 TS_NODE_COMPILER_OPTIONS="{\"rootDir\":\"$dir\"}" \
     node "$YARN_JS" "$@")
}

cmd_build() {
  local src="${1:-}"
  [[ -n "$src" && -f "$src/package.json" && -d "$src/web" ]] \
    || die "build needs a Lichtblick source tree (with package.json and web/), got '${src}'"
  local dst="$VIEWER_DIR/lichtblick"
  rm -rf "$dst" && mkdir -p "$dst"
  (cd "$src" && tar --exclude=./node_modules --exclude=./.git -cf - .) | tar -xf - -C "$dst"

  # No type-check plugin, no source maps (see the header).
  python3 - "$dst" <<'EOF'
import re, sys
root = sys.argv[1]
p = f"{root}/packages/suite-base/webpack.ts"
s = open(p).read()
s, n = re.subn(r"\n      new ForkTsCheckerWebpackPlugin\(\{.*?\n      \}\),", "", s, count=1, flags=re.S)
if n != 1:
    sys.exit(f"{p}: ForkTsCheckerWebpackPlugin block not found (another Lichtblick version?)")
open(p, "w").write(s)
p = f"{root}/web/webpack.config.ts"
s = open(p).read().replace('prodSourceMap: "source-map"', "prodSourceMap: false")
open(p, "w").write(s)
EOF

  # Install; a pinned version that the registry does not have ("Package not found", "Registry
  # failed to return reference") is replaced by the newest version it has, and the install tried again.
  local round log="$dst/yarn-install.log"
  for round in 1 2 3 4; do
    if yarn_in "$dst" install --mode=skip-build >"$log" 2>&1; then break; fi
    local pins=()
    while read -r spec; do
      local name="${spec%@npm:*}" newest
      newest="$(npm view "$name" version 2>/dev/null || true)"
      [[ -n "$newest" ]] || die "$name is not on the registry at all (see $log)"
      echo "registry lacks ${spec/@npm:/@}: using $name@$newest"
      pins+=("$name=$newest")
    done < <(sed -n -e 's/.*YN0035: [^ ]* \(.*@npm:[^:]*\): Package not found.*/\1/p' \
                    -e 's/.*YN0016: [^ ]* \(.*@npm:[^:]*\): Registry failed to return reference.*/\1/p' \
                    "$log" | sort -u)
    ((${#pins[@]})) || { tail -40 "$log" >&2; die "yarn install failed (see $log)"; }
    ((round < 4)) || die "yarn install still fails after replacing versions (see $log)"
    python3 - "$dst/package.json" "${pins[@]}" <<'EOF'
import json, sys
path, pins = sys.argv[1], dict(a.split("=", 1) for a in sys.argv[2:])
pkg = json.load(open(path))
pkg.setdefault("resolutions", {}).update(pins)
open(path, "w").write(json.dumps(pkg, indent=2) + "\n")
EOF
  done
  local base="$dst/node_modules/@lichtblick/tsconfig/base.json"
  if [[ -f "$base" ]] && ! grep -q ignoreDeprecations "$base"; then
    sed -i 's/"compilerOptions": {/"compilerOptions": {\n    "ignoreDeprecations": "6.0",/' "$base"
  fi
  yarn_in "$dst" web:build:prod
  [[ -f "$WEB/index.html" ]] || die "the build wrote no $WEB/index.html"
  echo "Lichtblick web build in $WEB"
}

cmd_shot() {
  local mcap="${1:-}" out="${2:-$REPO/docs/img/foxglove-replay.png}" time="${3:-}"
  [[ -f "$mcap" ]] || die "no MCAP file '${mcap}'"
  [[ -f "$WEB/index.html" ]] || die "no Lichtblick web build in $WEB: run '$0 build SRC' first"
  [[ -x "$CHROMIUM" ]] || die "no Chromium at $CHROMIUM: run '$0 setup' first"
  local args=(--web "$WEB" --mcap "$mcap" --layout "$LAYOUT" --out "$out"
              --chromium "$CHROMIUM" --deps "$VIEWER_DIR/driver"
              --width "${WIDTH:-1600}" --height "${HEIGHT:-900}")
  [[ -n "$time" ]] && args+=(--time "$time")
  node "$HERE/screenshot.cjs" "${args[@]}"
}

case "${1:-}" in
  setup) shift; cmd_setup "$@" ;;
  build) shift; cmd_build "$@" ;;
  shot) shift; cmd_shot "$@" ;;
  *) usage ;;
esac
