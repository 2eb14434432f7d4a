// ESLint for the browser's ES modules (static/js) and their node unit tests (tests/web/js): `make lint`.
// Besides eslint's recommended rules: modules talk through the interfaces they export (no `window.x = ...`
// globals) and do no work at import time (no top-level statement or initialiser calls anything but a function
// written in place: a constant table's IIFE); each page's entry module in static/js/pages wires them.
import js from "@eslint/js";
import globals from "globals";

const NO_GLOBALS = { selector: "AssignmentExpression > MemberExpression.left[object.name='window']",
  message: "no page globals: export an interface; the page's entry module (static/js/pages) wires it" };
const IMPORT_WORK = "no work at import time: export a create/bind function that the page's entry module calls";
const TOP_STATEMENTS = ["Expression", "If", "Switch", "Try", "Block", "For", "ForIn", "ForOf", "While", "DoWhile"];
const NO_IMPORT_WORK = [{ selector: `Program > :matches(${TOP_STATEMENTS.map((s) => `${s}Statement`).join(", ")})`,
  message: IMPORT_WORK },
  { selector: "Program > VariableDeclaration > VariableDeclarator > "
    + ":matches(CallExpression, AwaitExpression).init:not([callee.type=/FunctionExpression$/])", message: IMPORT_WORK }];

export default [
  js.configs.recommended,
  {
    files: ["static/js/**/*.js"],
    languageOptions: { ecmaVersion: 2024, sourceType: "module", globals: { ...globals.browser } },
    rules: { "no-restricted-syntax": ["error", NO_GLOBALS, ...NO_IMPORT_WORK] },
  },
  { files: ["static/js/pages/**/*.js"], rules: { "no-restricted-syntax": "off" } },
  {
    files: ["tests/web/js/**/*.mjs"],
    languageOptions: { ecmaVersion: 2024, sourceType: "module", globals: { ...globals.node, ...globals.browser } },
  },
  {
    rules: {
      eqeqeq: ["error", "smart"],
      "no-unused-vars": ["error", { args: "after-used", caughtErrors: "none" }],
      "no-var": "error",
      "prefer-const": "error",
    },
  },
  { ignores: ["static/vendor/**", "node_modules/**"] },
];
