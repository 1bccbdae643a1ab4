import { defineConfig } from "vite";

// `npm run dev` serves the console with hot reload and forwards the API and the streams to a
// running `octscan demo` (or `octscan serve`) on 127.0.0.1:8000; `npm run build` writes dist/,
// which the service serves at /.
const backend = process.env.OCTSCAN_BACKEND ?? "http://127.0.0.1:8000";

export default defineConfig({
  base: "./",
  build: { outDir: "dist", emptyOutDir: true, chunkSizeWarningLimit: 600 },
  server: {
    host: "127.0.0.1",
    proxy: {
      "/api": backend,
      "/ws": { target: backend.replace(/^http/, "ws"), ws: true },
    },
  },
});
